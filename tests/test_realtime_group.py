"""The README's one parallel run keeps every real-time loop on one worker (tests/conftest.py): each
test marked realtime, and each slow rig test, is in xdist group ``realtime``, so two 1 kHz loops
with their emulators never share the machine's cores. Checked on the tests this run collected."""

from __future__ import annotations

import pytest


def _group(item: pytest.Item) -> str | None:
    mark = item.get_closest_marker("xdist_group")
    return str(mark.args[0]) if mark is not None and mark.args else None


def test_every_real_time_loop_is_in_the_one_group(request: pytest.FixtureRequest) -> None:
    items = request.session.items
    loops = [
        it
        for it in items
        if it.get_closest_marker("realtime") is not None
        or ("/tests/rig/" in str(it.fspath).replace("\\", "/") and it.get_closest_marker("slow") is not None)
    ]
    if not loops:
        pytest.skip("no real-time test collected in this run (run it with the whole suite)")
    outside = [it.nodeid for it in loops if _group(it) != "realtime"]
    assert not outside, f"real-time tests outside xdist group 'realtime': {outside[:5]}"
    # only the loops are in it: a test that needs no loop would only lengthen the group
    extra = [it.nodeid for it in items if _group(it) == "realtime" and it not in loops]
    assert not extra, extra[:5]
