"""The load-cell cross-check on a plausible plant at the top of design/plant.md's motor Coulomb
friction (0.01-0.05 N m): the seed-21 draw of exo_cli.twin.recovery as it was (0.0497 N m) reeling the
cable in at 5-8 N during the force ramp-in reads a measured / current-implied ratio of 0.10-0.16
for over 0.5 s. It runs its trial without a stop, and a load-cell fault on the same plant is
still stopped by the same check: reason recorded, mode 0 sent, torque gone."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from exo_cli.plant.sim.faults import SimFault
from exo_cli.protocol import load_protocol
from exo_cli.run.session import SessionOptions, run_session
from exo_cli.trial.reader import load_trial

DISAGREE = "load cell and motor current disagree"
#: the check as it was: no friction allowance (the bare ratio)
BARE = {"safety.force_check_coulomb_nm": 0.0, "safety.force_check_viscous_nm_s_per_rad": 0.0}


#: the plant exo_cli.twin.recovery.draw_plant drew for seed 21 when it tripped the bare ratio (its
#: draw has grown since), set at the protocol level as it was then. Two of its values never took
#: effect: S1 sets its own interface.stiffness_scale (0.8) and interface.bending_ratio (0.55), which
#: win over the protocol's, and the draw's 1.446 and 0.569 were silently dropped; an override that
#: every subject sets again is now refused (exo_cli.protocol.overrides), so they are left out here,
#: and the trial is the one these tests always ran
SEED21_PLANT = {
    "cable.mu": 0.16716763832262066,
    "cable.stiffness_n_per_m": 44233.881182838726,
    "cable.pretension_n": 15.647017856126377,
    "interface.stiffness_low_n_per_m": 2267.293618766627,
    "interface.damping_n_s_per_m": 492.3242808897811,
    "drive.velocity_bandwidth_hz": 66.86046250210134,
    "drive.can_delay_s": 0.0019582664453658425,
    "drive.sensor_delay_s": 0.0016759821849217068,
    "load_cell.lowpass_hz": 25.915782078348368,
    "load_cell.noise_rms_n": 0.36882370261071484,
    "motor.coulomb_nm": 0.049709665109463716,
    "motor.backlash_rad": 0.008243733137457299,
    "interface.stiffening_per_m": 81.35652183179354,
}


def seed21_overrides(**extra: Any) -> dict[str, Any]:
    overrides: dict[str, Any] = {f"plant.{k}": v for k, v in SEED21_PLANT.items()}
    overrides["timing.cycles"] = 1
    overrides.update(extra)
    return overrides


def run(protocol_path: Path, out: Path, faults: list[SimFault] | None = None, **extra: Any) -> Any:
    proto = load_protocol(protocol_path, seed21_overrides(**extra))
    res = run_session(proto, [proto.subjects[0]], SessionOptions(out=out, seed=21, faults=faults or []))
    return res.outcomes[0]


def test_the_seed21_plant_runs_without_a_false_stop(protocol_path: Path, tmp_path: Path) -> None:
    out = run(protocol_path, tmp_path)
    assert out.status == "complete", out.reason
    trial = load_trial(out.path)
    sig = trial.signals
    # the condition that tripped the bare ratio is really there: low force, friction-sized current
    implied = np.abs(sig["motor_current"]) * 0.2886 * 36 / 0.05
    ramp = (sig["time"] > 1.0) & (sig["time"] < 1.8)
    assert np.median(implied[ramp]) > 40.0 and np.median(sig["force"][ramp] / implied[ramp]) < 0.3


def test_the_bare_ratio_stops_the_seed21_plant(protocol_path: Path, tmp_path: Path) -> None:
    """Without the friction allowance (the check as it was) this plant is stopped in the ramp-in."""
    out = run(protocol_path, tmp_path, **BARE)
    assert out.status == "aborted" and DISAGREE in out.reason
    stop = next(e for e in load_trial(out.path).events if e.kind != "tare")
    assert 1.0 < stop.time_s < 2.0


@pytest.mark.parametrize(
    ("at_s", "value"),
    [(5.0, -150.0), (9.0, -150.0), (9.0, 150.0)],  # near the peak force, and near upright (both ways)
)
def test_a_drifting_load_cell_on_the_seed21_plant_is_stopped(
    protocol_path: Path, tmp_path: Path, at_s: float, value: float
) -> None:
    out = run(protocol_path, tmp_path, faults=[SimFault(kind="load-cell-drift", at_s=at_s, value=value)])
    assert out.status == "aborted" and DISAGREE in out.reason, out.reason
    trial = load_trial(out.path)
    assert trial.status == "aborted" and DISAGREE in trial.attrs["abort_reason"]
    stops = [e for e in trial.events if e.kind != "tare"]
    assert len(stops) == 1 and DISAGREE in stops[0].message
    stop_t = stops[0].time_s
    assert at_s < stop_t <= at_s + 2.0
    sig = trial.signals
    after = sig["time"] >= stop_t - 1e-9
    assert np.all(sig["drive_mode"][after] == 0)
    assert sig["time"][after][-1] - stop_t >= 0.1 - 1e-9
    assert trial.truth is not None
    assert np.all(np.abs(trial.truth["motor_torque"][sig["time"] > stop_t + 0.01]) < 1e-3)


#: design/plant.md's corner: friction at the top of both ranges, mu at its top, the slowest
#: velocity loop and the softest cable (with the bare ratio it stops paying out at 210 N, ratio 4.2)
CORNER = {
    "plant.motor.coulomb_nm": 0.05,
    "plant.motor.viscous_nm_s_per_rad": 1e-3,
    "plant.cable.mu": 0.2,
    "plant.drive.velocity_bandwidth_hz": 50.0,
    "plant.cable.stiffness_n_per_m": 20_000.0,
    "plant.cable.pretension_n": 5.0,
    "plant.drive.can_delay_s": 0.002,
    "plant.drive.sensor_delay_s": 0.002,
    "plant.load_cell.lowpass_hz": 20.0,
    "timing.cycles": 1,
}


def test_the_friction_corner_runs_without_a_false_stop(protocol_path: Path, tmp_path: Path) -> None:
    for extra, status in (({}, "complete"), (BARE, "aborted")):
        proto = load_protocol(protocol_path, {**CORNER, **extra})
        out = run_session(proto, [proto.subject("S1")], SessionOptions(out=tmp_path, seed=1, force=True)).outcomes[0]
        assert out.status == status, out.reason
        if status == "aborted":
            assert DISAGREE in out.reason
