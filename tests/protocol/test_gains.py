"""A copy of a protocol with new PID gains: only the gains change, comments stay."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from exo_cli.errors import ConfigError
from exo_cli.protocol.gains import set_pid_gains


def test_only_the_gains_change_in_the_bundled_protocol(protocol_path: Path) -> None:
    text = protocol_path.read_text()
    out = set_pid_gains(
        text, {"kp_rad_s_per_n": 2.5, "ki_rad_s2_per_n": 17.25}, source="p.toml", note="retuned  on\nS1"
    )
    old, new = tomllib.loads(text), tomllib.loads(out)
    assert new["controller"]["pid"]["kp_rad_s_per_n"] == 2.5
    assert new["controller"]["pid"]["ki_rad_s2_per_n"] == 17.25
    new["controller"]["pid"].update(kp_rad_s_per_n=old["controller"]["pid"]["kp_rad_s_per_n"])
    new["controller"]["pid"].update(ki_rad_s2_per_n=old["controller"]["pid"]["ki_rad_s2_per_n"])
    assert new == old
    # every comment line of the original is still there, and the note, on one line
    assert all(line in out.splitlines() for line in text.splitlines() if line.lstrip().startswith("#"))
    assert "# retuned on S1" in out.splitlines()
    assert len(out.splitlines()) == len(text.splitlines()) + 1


def test_a_missing_gain_or_table_is_added() -> None:
    text = 'name = "x"\n\n[controller.pid]\nkp_rad_s_per_n = 1.0  # keep me\n'
    out = set_pid_gains(text, {"kp_rad_s_per_n": 3.0, "ki_rad_s2_per_n": 4.0}, source="x.toml")
    assert "kp_rad_s_per_n = 3  # keep me" in out
    assert tomllib.loads(out)["controller"]["pid"] == {"kp_rad_s_per_n": 3.0, "ki_rad_s2_per_n": 4.0}
    bare = set_pid_gains('name = "x"', {"kp_rad_s_per_n": 3.0}, source="x.toml")
    assert tomllib.loads(bare) == {"name": "x", "controller": {"pid": {"kp_rad_s_per_n": 3.0}}}


def test_a_gain_in_another_table_is_left_alone() -> None:
    text = "[other]\nkp_rad_s_per_n = 9.0\n[controller.pid]\nkp_rad_s_per_n = 1.0\n"
    out = set_pid_gains(text, {"kp_rad_s_per_n": 2.0}, source="x.toml")
    assert tomllib.loads(out) == {"other": {"kp_rad_s_per_n": 9.0}, "controller": {"pid": {"kp_rad_s_per_n": 2.0}}}


@pytest.mark.parametrize(
    "text",
    [
        "[controller]\npid = { kp_rad_s_per_n = 1.0 }\n",  # an inline table: cannot be edited line by line
        "[controller]\npid.kp_rad_s_per_n = 1.0\n",  # dotted keys under [controller]
    ],
)
def test_a_layout_it_cannot_edit_is_one_sentence(text: str) -> None:
    with pytest.raises(ConfigError, match=r"^x\.toml: .*set (them|the values) by hand\.$"):
        set_pid_gains(text, {"kp_rad_s_per_n": 2.0}, source="x.toml")
