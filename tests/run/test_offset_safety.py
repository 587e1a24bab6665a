"""A load-cell zero offset of 5 N either way (issue 11): the closed loop keeps the cable taut (the
true tension stays above zero whenever the loop is on and the reference is at or above its
minimum tension), the trial completes, and a real slack or broken cable is still stopped by the
supervisor, at a loaded moment and standing upright at the minimum tension. Short trials: the
offset comes from a fast, large thermal drift configured for the test (the healthy model drifts
well under a newton over minutes)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from exo_cli.plant.sim.faults import DEFAULT_VALUES, SimFault
from exo_cli.protocol import load_protocol
from exo_cli.run.session import SessionOptions, run_session
from exo_cli.trial.reader import Trial, load_trial

# settled drift and warm-up time constant giving an offset of about 5 N after the 0.5 s tare
DRIFT_N = {+5.0: 6.5, -5.0: -6.5}
WARM_TAU_S = 1.0


def offset_overrides(offset: float, **more: Any) -> dict[str, Any]:
    return {
        "plant.load_cell.drift_n": DRIFT_N[offset],
        "plant.load_cell.warm_up_tau_s": WARM_TAU_S,
        **more,
    }


def run(
    protocol_path: Path, out: Path, overrides: dict[str, Any], cycles: int = 2, faults: list[SimFault] | None = None
) -> Trial:
    proto = load_protocol(protocol_path, overrides)
    res = run_session(proto, [proto.subject("S1")], SessionOptions(cycles=cycles, out=out, faults=faults or []))
    return load_trial(res.outcomes[0].path)


def effective_offset(trial: Trial) -> float:
    """What the load cell reads above the true tension, after the drift has settled (t > 5 s)."""
    assert trial.truth is not None
    late = trial.signals["time"] > 5.0
    return float(np.median(trial.signals["force"][late] - trial.truth["tension_exo"][late]))


@pytest.mark.parametrize("offset", [+5.0, -5.0])
def test_an_offset_of_5_n_does_not_slacken_the_cable(offset: float, protocol_path: Path, tmp_path: Path) -> None:
    trial = run(protocol_path, tmp_path, offset_overrides(offset))
    assert trial.status == "complete", trial.attrs.get("abort_reason")
    assert effective_offset(trial) == pytest.approx(offset, abs=0.4)
    assert trial.truth is not None
    sig, true = trial.signals, trial.truth["tension_exo"]
    floor = 8.0  # controller.pid.min_tension_n's default
    on = (sig["time"] > 0.5 + 1.0) & (sig["drive_mode"] == 1)  # after the tare and the ramp-in
    assert np.all(sig["force_ref"][on] >= floor - 1e-9)
    # taut throughout: the true tension never reaches zero; standing, it sits near floor - offset
    assert true[on].min() > 1.0
    upright = on & (sig["cycle"] < 0)
    assert np.median(true[upright]) == pytest.approx(floor - offset, abs=1.0)


def test_without_the_floor_a_positive_offset_slackens_the_cable(protocol_path: Path, tmp_path: Path) -> None:
    """The same +5 N offset with the minimum tension off (the loop before issue 11): the loop pays
    out into slack standing upright, what the test above guards against."""
    trial = run(protocol_path, tmp_path, offset_overrides(+5.0, **{"controller.pid.min_tension_n": 0.0}), cycles=1)
    assert trial.truth is not None
    sig = trial.signals
    standing = (sig["time"] > 1.5) & (sig["time"] < 2.0)
    assert trial.truth["tension_exo"][standing].min() == 0.0


@pytest.mark.parametrize("offset", [+5.0, -5.0])
@pytest.mark.parametrize("kind", ["cable-break", "cable-slack"])
@pytest.mark.parametrize("at_s", [1.8, 5.0])
def test_a_real_slack_or_break_is_still_stopped(
    offset: float, kind: str, at_s: float, protocol_path: Path, tmp_path: Path
) -> None:
    """At 5 s (mid-flexion, loaded) the force drop is caught at once; at 1.8 s (standing at the
    minimum tension, after the ramp-in) the force hardly changes and the take-up check must see
    the motor reel in cable that carries no force, whatever the offset."""
    fault = SimFault(kind=kind, at_s=at_s, value=DEFAULT_VALUES.get(kind, 0.0))
    trial = run(protocol_path, tmp_path, offset_overrides(offset), cycles=1, faults=[fault])
    assert trial.status == "aborted"
    reason = trial.attrs["abort_reason"]
    assert "slipped or broke" in reason or "without force" in reason, reason
    stops = [e for e in trial.events if e.kind not in ("tare", "rest")]
    assert len(stops) == 1
    # standing at 8 N with +5 N of offset the error is only 3 N, so the loop reels the loose cable
    # in slowly: 50 mm take a second or so (nothing pulls on the wearer meanwhile)
    assert at_s <= stops[0].time_s <= at_s + 2.0, stops[0].time_s - at_s
    sig = trial.signals
    assert np.all(sig["drive_mode"][sig["time"] >= stops[0].time_s - 1e-9] == 0)


#: an amplifier zero far above one tick's force step at the defaults (max_force_rate_n_s 15 kN/s
#: at 1 kHz: 15 N), a few per cent of the 445-890 N load cells of design/plant.md
LARGE_ZERO_N = 40.0


#: an IMU mounted 8.6 deg off: the tare takes it (tare_max_angle_rad 20 deg), and it is above
#: the IMU's largest plausible step between two ticks (max_angle_step_rad 0.1)
LARGE_MOUNT_RAD = 0.15


@pytest.mark.parametrize(
    ("key", "value", "attr"),
    [
        ("plant.load_cell.offset_n", LARGE_ZERO_N, "force_offset_n"),
        ("subjects.*.plant.imu.mount_offset_rad", LARGE_MOUNT_RAD, "trunk_angle_zero_rad"),
    ],
)
def test_a_zero_above_one_ticks_step_is_tared_without_a_stop(
    key: str, value: float, attr: str, protocol_path: Path, tmp_path: Path
) -> None:
    """The upright tare takes the zero out; the first tick after it compares two readings on one
    zero (Supervisor.rezeroed). Before, the tick after the tare saw the whole zero as a step: a
    load-cell zero above 15 N stopped the trial as the drive was enabled ("cable force changed by
    -16 N in one tick", at 16 N), and so did an IMU mounted more than 0.1 rad off ("implausible
    IMU reading (-0.15 rad or rad/s)", at 0.15)."""
    trial = run(protocol_path, tmp_path, {key: value}, cycles=1)
    assert trial.status == "complete", trial.attrs.get("abort_reason")
    zero = float(trial.groups["tare"][attr])
    assert zero == pytest.approx(value, abs=2.0 if attr == "force_offset_n" else 0.02)
    if attr == "force_offset_n":
        assert abs(effective_offset(trial)) < 1.0


def test_a_break_is_still_stopped_with_a_large_zero(protocol_path: Path, tmp_path: Path) -> None:
    fault = SimFault(kind="cable-break", at_s=5.0, value=DEFAULT_VALUES.get("cable-break", 0.0))
    trial = run(protocol_path, tmp_path, {"plant.load_cell.offset_n": LARGE_ZERO_N}, cycles=1, faults=[fault])
    assert trial.status == "aborted"
    assert "slipped or broke" in trial.attrs["abort_reason"], trial.attrs["abort_reason"]
    stops = [e for e in trial.events if e.kind not in ("tare", "rest")]
    assert len(stops) == 1 and 5.0 <= stops[0].time_s <= 5.1


def test_the_rate_checks_compare_readings_on_one_zero() -> None:
    """Supervisor.rezeroed on its own: a reading of 40 N, then the same force on a zero moved by
    40 N, is no jump; without the call it is (the tare's and each rest's re-zero call it)."""
    from exo_cli.plant.base import S_FORCE, S_TIME, new_sensors
    from exo_cli.protocol.schema import SafetyConfig
    from exo_cli.safety import supervisor as sup

    for moved in (True, False):
        s = sup.Supervisor([SafetyConfig()], 1000.0)
        sensors = new_sensors(1)
        sensors[0, S_FORCE] = LARGE_ZERO_N
        assert s.check(sensors) == 0
        if moved:
            s.rezeroed(np.array([LARGE_ZERO_N]), np.zeros(1))
        sensors[0, S_FORCE] = 0.2
        sensors[0, S_TIME] = 1e-3
        assert s.check(sensors) == (0 if moved else 1)
        assert s.codes[0] == (sup.OK if moved else sup.FORCE_JUMP)
