"""The upright tare is checked before the drive is enabled: a trunk that moved during it, or was
not upright, would make a wrong zero of the assistance law, so the trial stops with the drive
never enabled (mode 0 in every row), the reason in /events and abort_reason."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from exo_cli.plant.sim.faults import SimFault
from exo_cli.protocol import load_protocol
from exo_cli.run.session import SessionOptions, run_session
from exo_cli.safety import supervisor as sup
from exo_cli.trial.reader import load_trial

PROTOCOL = Path(__file__).resolve().parents[2] / "protocols" / "stoop-8s.toml"


def _run(tmp_path: Path, overrides: dict[str, object] | None = None, faults: tuple[SimFault, ...] = ()) -> Path:
    proto = load_protocol(PROTOCOL, overrides)
    res = run_session(proto, [proto.subject("S1")], SessionOptions(cycles=1, out=tmp_path, faults=faults))
    return res.outcomes[0].path


def test_check_tare_codes() -> None:
    from exo_cli.protocol.schema import SafetyConfig

    s = sup.Supervisor([SafetyConfig()] * 3, 1000.0)
    n = s.check_tare(np.array([0.01, 0.6, 0.0]), np.array([0.01, 0.01, 0.2]))
    assert n == 2
    assert list(s.codes) == [sup.OK, sup.TARE_NOT_UPRIGHT, sup.TARE_NOT_STILL]
    assert "not upright" in sup.describe(int(s.codes[1]), float(s.detail[1]))
    assert "moved 11.5 deg" in sup.describe(int(s.codes[2]), float(s.detail[2]))


def test_a_trunk_moving_during_the_tare_is_never_assisted(tmp_path: Path) -> None:
    # 0.02 rad RMS of extra IMU noise from 50 ms: the angle spans about 8 deg over the tare
    path = _run(tmp_path, faults=(SimFault(kind="imu-noise", at_s=0.05, value=0.02),))
    trial = load_trial(path)
    assert trial.attrs["status"] == "aborted"
    assert "moved" in trial.attrs["abort_reason"] and "during the upright tare" in trial.attrs["abort_reason"]
    assert np.all(trial.signals["drive_mode"] == 0)  # the drive was never enabled
    stop = [e for e in trial.events if e.kind == "safety-stop"]
    assert len(stop) == 1 and stop[0].tick == 500  # at the end of the 0.5 s tare


@pytest.mark.parametrize("limit", [0.005])
def test_a_subject_not_upright_is_never_assisted(tmp_path: Path, limit: float) -> None:
    # the default IMU mounting offset is 1 deg: with a 0.3 deg limit the tare reads "not upright"
    path = _run(tmp_path, {"safety.tare_max_angle_rad": limit})
    trial = load_trial(path)
    assert trial.attrs["status"] == "aborted" and "not upright" in trial.attrs["abort_reason"]
    assert np.all(trial.signals["drive_mode"] == 0)


def test_a_still_upright_subject_passes_the_tare(tmp_path: Path) -> None:
    trial = load_trial(_run(tmp_path))
    assert trial.attrs["status"] == "complete"
