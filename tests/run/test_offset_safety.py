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
