"""Standing rests between blocks of cycles with a load-cell re-zero (timing.block_cycles and
rest_s): the force ramps down, the cable is unloaded, the drive is disabled (mode 0), the load cell
is re-zeroed, the force ramps back in; each re-zero is in /events and /tare; the cycle index
counts on across the blocks; the supervisor stays on throughout."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from exo_cli.plant.sim.faults import SimFault
from exo_cli.protocol import load_protocol
from exo_cli.run.session import SessionOptions, run_session
from exo_cli.trial.reader import Trial, load_trial

# a fast, large drift so that three cycles show it: +3 N settling with a 5 s time constant
DRIFT = {"plant.load_cell.drift_n": 3.0, "plant.load_cell.warm_up_tau_s": 5.0}
RESTS = {"timing.block_cycles": 1, "timing.rest_s": 7.0}


def run(protocol_path: Path, out: Path, overrides: dict[str, Any], faults: list[SimFault] | None = None) -> Trial:
    proto = load_protocol(protocol_path, overrides)
    res = run_session(proto, [proto.subject("S1")], SessionOptions(cycles=3, out=out, faults=faults or []))
    return load_trial(res.outcomes[0].path)


def load_cell_error(trial: Trial, cycle: int) -> float:
    assert trial.truth is not None
    m = trial.signals["cycle"] == cycle
    return float(np.mean(trial.signals["force"][m] - trial.truth["tension_exo"][m]))


@pytest.fixture(scope="module")
def trials(protocol_path: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Trial]:
    return {
        "rests": run(protocol_path, tmp_path_factory.mktemp("rests"), {**DRIFT, **RESTS}),
        "plain": run(protocol_path, tmp_path_factory.mktemp("plain"), DRIFT),
    }


def test_the_re_zero_removes_the_drift(trials: dict[str, Trial]) -> None:
    rests, plain = trials["rests"], trials["plain"]
    assert rests.status == plain.status == "complete"
    # without rests the drift accrued since the tare stays in the reading (about 3 N by cycle 2)
    assert load_cell_error(plain, 2) > 2.5
    # each re-zero takes out what accrued since the last: the error left is the drift after it
    assert abs(load_cell_error(rests, 2)) < 0.2
    tare = rests.groups["tare"]
    changes = np.asarray(tare["rezero_change_n"])
    # the drift accrued between the tare (mean over 0-0.5 s) and each re-zero (at 16 s and 31 s)
    tare_drift = 3.0 * (1 - np.mean(np.exp(-np.arange(0, 0.5, 1e-3) / 5.0)))
    expected = 3.0 * (1 - np.exp(-np.array([16.0, 31.0]) / 5.0)) - tare_drift
    assert np.cumsum(changes) == pytest.approx(expected, abs=0.05)
    assert np.asarray(tare["rezero_time_s"]) == pytest.approx([2 + 8 + 6, 2 + 16 + 7 + 6], abs=1e-9)
    offsets = np.asarray(tare["rezero_force_offset_n"])
    # the upright tare's offset stays in force_offset_n; each re-zero moves it by its change
    assert offsets == pytest.approx(tare["force_offset_n"] + np.cumsum(changes))
    assert np.asarray(tare["rezero_upright_angle_rad"]) == pytest.approx([0.0, 0.0], abs=0.01)
    assert "rezero_time_s" not in plain.groups["tare"]


def test_the_rest_is_recorded_and_the_drive_disabled(trials: dict[str, Trial]) -> None:
    trial = trials["rests"]
    assert trial.truth is not None
    sig, true = trial.signals, trial.truth["tension_exo"]
    t = sig["time"]
    # the cycle index counts on across the blocks; the rests are cycle -1, phase -1
    assert list(np.unique(sig["cycle"])) == [-1, 0, 1, 2]
    rest = (t >= 10.0) & (t < 17.0)
    assert np.all(sig["cycle"][rest] == -1) and np.all(sig["phase"][rest] == -1)
    # ramp down (mode 1), pay out (mode 1), disabled (mode 0) including the re-zero window, ramp in
    disabled = (t >= 11.5) & (t < 16.0)
    assert np.all(sig["drive_mode"][disabled] == 0)
    assert np.all(sig["drive_mode"][(t >= 16.0) & (t < 17.0)] == 1)
    # the cable is unloaded while the load cell is re-zeroed
    window = (t >= 15.5) & (t < 16.0)
    assert true[window].max() < 0.05
    assert np.all(sig["force_ref"][disabled] == 0.0)
    kinds = [(e.kind, e.message) for e in trial.events]
    assert sum(k == "rest" for k, _ in kinds) == 6  # three stages announced per rest
    rezeros = [m for k, m in kinds if k == "tare" and "re-zeroed" in m]
    assert len(rezeros) == 2 and "rest 1/2" in rezeros[0] and "rest 2/2" in rezeros[1]


def test_the_supervisor_stays_on_during_a_rest(protocol_path: Path, tmp_path: Path) -> None:
    """An IMU dropout while the drive is disabled in a rest is still a stop."""
    trial = run(protocol_path, tmp_path, {**DRIFT, **RESTS}, faults=[SimFault(kind="imu-dropout", at_s=13.0)])
    assert trial.status == "aborted" and "no valid IMU frame" in trial.attrs["abort_reason"]
    stop = [e for e in trial.events if e.kind == "dropout"]
    assert len(stop) == 1 and 13.0 <= stop[0].time_s <= 13.0 + 0.021
    assert np.all(trial.signals["drive_mode"][trial.signals["time"] >= 13.0] == 0)
