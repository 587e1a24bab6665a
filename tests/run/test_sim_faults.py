"""Every fault switch of the simulated plant is answered by the plant-independent supervisor:
the stop comes within its timeout plus one tick, the drive gets mode 0 at once and for at least
100 ms, the reason is in /events and abort_reason, and the file is readable and aborted."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from exo_cli.plant.sim.faults import DEFAULT_VALUES, FAULT_KINDS, SimFault
from exo_cli.protocol import load_protocol
from exo_cli.run.session import SessionOptions, run_session
from exo_cli.trial.reader import load_trial

AT_S = 5.0  # mid-flexion of the first cycle, force near its peak
TICK = 1e-3

# fault -> (words expected in the reason, the latest the stop may come after the injection)
EXPECT: dict[str, tuple[str, float]] = {
    "drive-dropout": ("no DriveStatus", 0.010 + TICK),
    "imu-dropout": ("no valid IMU frame", 0.020 + TICK),
    "imu-freeze": ("no valid IMU frame", 0.020 + TICK),
    "imu-noise": ("implausible IMU", TICK),
    "imu-nan": ("non-finite trunk angle", TICK),
    "force-nan": ("non-finite cable force", TICK),
    "force-spike": ("above the hard limit", TICK),
    "load-cell-drift": ("load cell and motor current disagree", 2.0),
    "load-cell-saturation": ("above the hard limit", TICK),
    "cable-slack": ("slipped or broke", 3 * TICK),
    "cable-break": ("slipped or broke", 3 * TICK),
    "drive-fault": ("drive fault flags", 3 * TICK),
    "drive-ignores": ("counter_echo lags", 8 * TICK),
}


def test_every_fault_kind_has_an_expectation() -> None:
    assert set(EXPECT) == set(FAULT_KINDS)


@pytest.mark.parametrize("kind", sorted(FAULT_KINDS))
def test_fault_is_stopped_and_recorded(kind: str, protocol_path: Path, tmp_path: Path) -> None:
    proto = load_protocol(protocol_path)
    fault = SimFault(kind=kind, at_s=AT_S, value=DEFAULT_VALUES.get(kind, 0.0))
    res = run_session(proto, [proto.subject("S1")], SessionOptions(cycles=1, out=tmp_path, faults=[fault]))
    words, latest = EXPECT[kind]
    out = res.outcomes[0]
    assert out.status == "aborted"
    assert words in out.reason
    trial = load_trial(out.path)
    assert trial.status == "aborted" and words in trial.attrs["abort_reason"]
    stops = [e for e in trial.events if e.kind not in ("tare",)]
    assert len(stops) == 1 and words in stops[0].message
    stop_t = stops[0].time_s
    assert AT_S <= stop_t <= AT_S + latest + 1e-9, (kind, stop_t - AT_S)
    # mode 0 from the stop tick on, for at least 100 ms, recorded
    sig = trial.signals
    after = sig["time"] >= stop_t - 1e-9
    assert np.all(sig["drive_mode"][after] == 0)
    assert sig["time"][after][-1] - stop_t >= 0.1 - 1e-9
    assert np.all(sig["drive_mode"][(sig["time"] > 1.0) & (sig["time"] < AT_S)] == 1)
    # the plant really lost its torque (the drive applies mode 0 after the CAN delay); a drive
    # that ignores its commands ignores mode 0 too: only its own command watchdog (the host goes
    # silent once the hold is over) or the hardware stop removes the torque
    assert trial.truth is not None
    torque = np.abs(trial.truth["motor_torque"][sig["time"] > stop_t + 0.01])
    if kind == "drive-ignores":
        assert torque.max() > 1e-3
    else:
        assert np.all(torque < 1e-3)


def test_nominal_run_has_no_stop(protocol_path: Path, tmp_path: Path) -> None:
    proto = load_protocol(protocol_path)
    for mode in ("closed-loop",):
        res = run_session(proto, proto.subjects, SessionOptions(cycles=2, out=tmp_path, mode=mode))
        assert [o.status for o in res.outcomes] == ["complete"] * 3


def test_a_stop_before_any_cycle_prints_no_tracking_error(protocol_path: Path, tmp_path: Path) -> None:
    """The result line of a trial stopped during the lead-in says so instead of 'nan N'."""
    from typer.testing import CliRunner

    from exo_cli.cli.main import app

    res = CliRunner().invoke(
        app,
        [
            "run-trial",
            str(protocol_path),
            "-s",
            "S1",
            "--cycles",
            "1",
            "--fault",
            "drive-dropout@0.5",
            "-o",
            str(tmp_path),
            "-q",
        ],
    )
    assert res.exit_code == 3, res.output
    assert "no tracking error: the trial stopped before any cycle" in res.output
    assert "nan" not in res.output
