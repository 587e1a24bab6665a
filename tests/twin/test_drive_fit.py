"""The drive's fit (``identify.refine_drive``): it tells the round trip's command side from its
sensor side. With the rest of the plant true and the fit started from an equal split and a
bandwidth 15 % off, the share and the bandwidth come out at the plant's, on recordings whose
split leans either way. (Not at the ends of design/plant.md's 1-2 ms, where a whole tick moved
from one side to the other keeps both sides in range: identify.share_bounds.)"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from exo_cli.protocol import load_protocol
from exo_cli.run.session import SessionOptions, run_session
from exo_cli.twin.identify import refine_drive, split_cycles, true_named
from exo_cli.twin.recovery import strip
from exo_cli.twin.replay import Recording, load_recording

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"


def _overrides(can_delay_s: float, sensor_delay_s: float) -> dict[str, float]:
    return {
        "subjects.*.plant.drive.can_delay_s": can_delay_s,
        "subjects.*.plant.drive.sensor_delay_s": sensor_delay_s,
        "timing.cycles": 3,
    }


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Callable[[float, float, int], Recording]:
    """The first subject's 3-cycle trial with the given delays and seed, stripped, as a
    recording: each made once in the module (the (1.9 ms, 1.1 ms) trial of seed 5 serves both
    the one-file and the two-file test); the tests only read them."""
    made: dict[tuple[float, float, int], Recording] = {}

    def get(can_delay_s: float, sensor_delay_s: float, seed: int) -> Recording:
        key = (can_delay_s, sensor_delay_s, seed)
        if key not in made:
            proto = load_protocol(PROTOCOL, _overrides(can_delay_s, sensor_delay_s))
            out = tmp_path_factory.mktemp(f"drive-{seed}")
            path = run_session(proto, [proto.subjects[0]], SessionOptions(out=out, seed=seed)).outcomes[0].path
            strip(path)
            made[key] = load_recording(path)
        return made[key]

    return get


@pytest.mark.parametrize(("can_delay_s", "sensor_delay_s"), [(0.0012, 0.0017), (0.0019, 0.0011)])
def test_the_drive_fit_tells_the_command_side_from_the_sensor_side(
    recording: Callable[[float, float, int], Recording], can_delay_s: float, sensor_delay_s: float
) -> None:
    proto = load_protocol(PROTOCOL, _overrides(can_delay_s, sensor_delay_s))
    subject = proto.subjects[0]
    true = proto.sim_params[subject.id]
    assert (true.drive.can_delay_s, true.drive.sensor_delay_s) == (can_delay_s, sensor_delay_s)
    rec = recording(can_delay_s, sensor_delay_s, 5)
    around = true_named(true)
    share = around.pop("command_share")
    bandwidth = around["velocity_bandwidth_hz"]
    around["velocity_bandwidth_hz"] = 1.15 * bandwidth  # started off the truth, and from an equal split
    fit = refine_drive([rec], [split_cycles(rec).train], around)
    assert fit.command_share == pytest.approx(share, abs=0.04)
    assert fit.share_ci[0] <= share <= fit.share_ci[1]
    assert fit.bandwidth_hz == pytest.approx(bandwidth, rel=0.05)
    assert fit.delay_s == pytest.approx(can_delay_s + sensor_delay_s, abs=1e-4)


def test_the_drive_fit_takes_every_closed_loop_file(recording: Callable[[float, float, int], Recording]) -> None:
    """Two recordings of one plant (two seeds: other noise, other sheath bends) fitted together:
    the drive is the device's, so both files' replays join one fit, and its (file, cycle)
    clusters give the intervals. The split, the bandwidth and the round trip come out as from one."""
    can_delay_s, sensor_delay_s = 0.0019, 0.0011
    proto = load_protocol(PROTOCOL, _overrides(can_delay_s, sensor_delay_s))
    subject = proto.subjects[0]
    recs = [recording(can_delay_s, sensor_delay_s, seed) for seed in (5, 6)]
    around = true_named(proto.sim_params[subject.id])
    share = around.pop("command_share")
    bandwidth = around["velocity_bandwidth_hz"]
    around["velocity_bandwidth_hz"] = 1.15 * bandwidth
    fit = refine_drive(recs, [split_cycles(r).train for r in recs], around)
    assert fit.command_share == pytest.approx(share, abs=0.04)
    # the interval's end falls on a grid point, here the true share itself: equal within rounding
    assert fit.share_ci[0] - 1e-9 <= share <= fit.share_ci[1] + 1e-9
    assert fit.bandwidth_hz == pytest.approx(bandwidth, rel=0.05)
    assert fit.bandwidth_ci[0] <= bandwidth <= fit.bandwidth_ci[1]
    assert fit.delay_s == pytest.approx(can_delay_s + sensor_delay_s, abs=1e-4)


def test_a_column_whose_forward_replay_was_stopped_is_taken_backward() -> None:
    """``identify.difference_columns``: where the supervisor stopped the forward point's replay
    (its residual is the stop's, here a cliff of 1e3), the column is the backward difference,
    the plant's slope; the other columns stay forward."""
    import numpy as np

    from exo_cli.twin.identify import difference_columns

    def residual(x: np.ndarray) -> np.ndarray:
        r = np.array([2.0 * x[0] + x[1], x[0] - 3.0 * x[1]])
        return r + (1e3 if x[0] > 1.0 else 0.0)  # past x0 = 1 the replay is stopped

    calls: list[int] = []

    def run(xs: list[np.ndarray]) -> list[np.ndarray]:
        calls.append(len(xs))
        return [residual(x) for x in xs]

    x = np.array([0.99, 0.5])
    J = difference_columns(run, x, 0.02, lambda p: bool(p[0] > 1.0))
    np.testing.assert_allclose(J, [[2.0, 1.0], [1.0, -3.0]], atol=1e-9)
    assert calls == [3, 1]  # the point and its forward points in one batch, the backward one after
    naive = difference_columns(run, x, 0.02, lambda p: False)
    assert abs(naive[0, 0]) > 1e4  # without the stop known, the cliff's column


def test_each_side_of_the_round_trip_stays_within_plant_md_range() -> None:
    """``identify.share_bounds``: the command side's share keeps both sides within 1-2 ms; a round
    trip outside 2-4 ms (no such split) falls back to a share of 0.2-0.8."""
    from exo_cli.twin.identify import share_bounds

    assert share_bounds(0.003) == pytest.approx((1 / 3, 2 / 3))
    assert share_bounds(0.0025) == pytest.approx((0.4, 0.6))
    assert share_bounds(0.0039) == pytest.approx((1.9 / 3.9, 2.0 / 3.9))
    assert share_bounds(0.005) == (0.2, 0.8)
    assert share_bounds(0.0015) == (0.2, 0.8)


def test_the_compiled_drive_replay_is_the_tick_by_tick_one(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``drive_replay`` runs its ticks in one compiled call (``drive_fit._playback``) where the
    plant hands out its kernel arrays: the same kernel calls in the same order as the plant's
    methods tick by tick, so the motor velocity and current are the same to the last bit."""
    import numpy as np

    from exo_cli.plant.sim.plant import SimPlant
    from exo_cli.twin.drive_fit import drive_replay
    from exo_cli.twin.intervals import NOMINAL
    from exo_cli.twin.replay import params_from_flat

    proto = load_protocol(PROTOCOL, {"timing.cycles": 1})
    path = run_session(proto, [proto.subjects[0]], SessionOptions(out=tmp_path, seed=3)).outcomes[0].path
    strip(path)
    rec = load_recording(path)
    other = params_from_flat({"drive.velocity_bandwidth_hz": 80.0, "drive.can_delay_s": 0.0018})
    compiled = drive_replay(rec, [NOMINAL, other], 3000)
    monkeypatch.setattr(SimPlant, "kernel_arrays", lambda self: None)  # every tick through the methods
    per_tick = drive_replay(rec, [NOMINAL, other], 3000)
    assert compiled.shape == (2, 2, 3000)
    assert np.array_equal(compiled, per_tick)
    assert not np.array_equal(compiled[0], compiled[1])  # the two plants differ: the test can fail
