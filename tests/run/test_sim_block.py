"""The compiled block of plain ticks (exo_cli/run/sim_block.py) gives the same trial, bit for bit,
as the loop's tick-by-tick path: the tare, a standing rest, a safety stop mid-trial, open loop."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from exo_cli.protocol import load_protocol
from exo_cli.protocol.load import Protocol, protocol_from_table
from exo_cli.run import sim_block
from exo_cli.run.batch import Variant, run_batch
from exo_cli.run.session import SessionOptions, run_session
from exo_cli.trial.reader import Trial

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"


def _variants(edit: Callable[[dict], None] | None = None, seeds: tuple[int, ...] = (0, 1)) -> list[Variant]:
    import tomllib

    table = tomllib.loads(PROTOCOL.read_text())
    table["timing"]["cycles"] = 2
    if edit is not None:
        edit(table)
    proto: Protocol = protocol_from_table(table, PROTOCOL.read_text(), PROTOCOL)
    return [Variant(proto, s, seed) for s in proto.subjects for seed in seeds]


def _both(variants: list[Variant], monkeypatch: pytest.MonkeyPatch) -> tuple[list[Trial], list[Trial]]:
    fast = run_batch(variants, truth=True)
    monkeypatch.setattr(sim_block, "ENABLED", False)
    slow = run_batch(variants, truth=True)
    monkeypatch.setattr(sim_block, "ENABLED", True)
    return fast, slow


def _same(a: list[Trial], b: list[Trial]) -> None:
    for x, y in zip(a, b, strict=True):
        assert x.attrs["status"] == y.attrs["status"] and x.attrs["abort_reason"] == y.attrs["abort_reason"]
        assert x.events == y.events
        for group in ("signals", "truth"):
            gx, gy = getattr(x, group), getattr(y, group)
            assert set(gx) == set(gy)
            for name in gx:
                assert gx[name].dtype == gy[name].dtype and gx[name].tobytes() == gy[name].tobytes(), (group, name)


def test_plain_trial_is_the_same_bit_for_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    _same(*_both(_variants(), monkeypatch))


def test_open_loop_and_a_rest_are_the_same(monkeypatch: pytest.MonkeyPatch) -> None:
    def edit(t: dict) -> None:
        t["controller"]["mode"] = "open-loop"

    def rests(t: dict) -> None:
        t["timing"]["cycles"] = 2
        t["timing"]["block_cycles"] = 1
        t["timing"]["rest_s"] = 7.0

    _same(*_both(_variants(edit, seeds=(3,)), monkeypatch))
    fast, slow = _both(_variants(rests, seeds=(4,)), monkeypatch)
    _same(fast, slow)
    timing = _variants(rests, seeds=(4,))[0].protocol.body.timing
    assert timing.has_rests and fast[0].signals["time"].size == timing.n_ticks


def test_a_stop_of_some_plants_is_the_same(monkeypatch: pytest.MonkeyPatch) -> None:
    """A trunk-angle limit that some subjects' deeper bends cross mid-trial: each stops at the
    same tick with the same reason, and the others run on, whichever path ran the ticks."""

    def edit(t: dict) -> None:
        t["safety"]["trunk_angle_max_rad"] = 1.9

    fast, slow = _both(_variants(edit, seeds=(0, 1, 2)), monkeypatch)
    _same(fast, slow)
    statuses = {t.attrs["status"] for t in fast}
    assert "aborted" in statuses, "the limit was meant to stop some plants"
    lengths = {t.signals["time"].size for t in fast}
    assert len(lengths) > 1 or statuses == {"aborted"}


def test_session_files_are_the_same(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The files of run-trial (writer thread, ring buffer) hold the same samples either way."""
    proto = load_protocol(PROTOCOL)
    fast = run_session(proto, proto.subjects[:2], SessionOptions(cycles=1, out=tmp_path / "fast", seed=5))
    monkeypatch.setattr(sim_block, "ENABLED", False)
    slow = run_session(proto, proto.subjects[:2], SessionOptions(cycles=1, out=tmp_path / "slow", seed=5))
    import h5py

    for a, b in zip(fast.outcomes, slow.outcomes, strict=True):
        with h5py.File(a.path, "r") as fa, h5py.File(b.path, "r") as fb:
            for group in ("signals", "truth"):
                for name in fa[group]:
                    assert np.array_equal(fa[group][name][()], fb[group][name][()], equal_nan=True), name
            assert fa.attrs["status"] == fb.attrs["status"]


def test_stops_within_one_block_are_each_plants_own(monkeypatch: pytest.MonkeyPatch) -> None:
    """The block runs plant by plant: here plant 0 runs past the tick where plant 1, later in the
    batch, must stop (its trunk-angle limit a little shallower: the same subject and seed, so the
    same bend, a few ticks earlier, in the same block of ticks). Every plant goes back to the
    block's start and on to plant 1's tick; the loop stops plant 1 there, plant 0 at its own tick,
    and plant 2 (no limit crossed) runs the whole trial: each as the tick-by-tick loop does, bit
    for bit, each stopped at once (mode 0, no reference sent) and for its hold only."""

    def limit(angle: float) -> Callable[[dict], None]:
        def edit(t: dict) -> None:
            t["safety"]["trunk_angle_max_rad"] = angle

        return edit

    variants = [_variants(limit(a), seeds=(0,))[0] for a in (1.02, 1.0, 3.0)]
    fast, slow = _both(variants, monkeypatch)
    _same(fast, slow)
    stop0, stop1 = (t.events[0].tick for t in fast[:2])
    assert stop1 < stop0 and (stop0 - 1) // 250 == (stop1 - 1) // 250, "the two stops in one block"
    assert [t.attrs["status"] for t in fast] == ["aborted", "aborted", "complete"]
    hold = int(np.ceil(variants[0].protocol.body.safety.stop_hold_s * variants[0].protocol.body.timing.rate_hz))
    for t, k in ((fast[0], stop0), (fast[1], stop1)):
        s = t.signals
        assert s["time"].size == k + hold + 1  # the stop's hold, then the trial ends
        assert np.all(s["drive_mode"][k:] == 0) and np.all(s["velocity_ref"][k:] == 0.0)
        assert np.any(s["drive_mode"][:k] != 0)  # it was driving before
    assert fast[2].signals["time"].size == variants[2].protocol.body.timing.n_ticks
