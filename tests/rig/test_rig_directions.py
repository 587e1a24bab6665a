"""Directions (design/rig-interface.md): positive velocity and current wind cable in. A rig wired
the other way round is configured in the rig file (``[drive] direction = -1``) and handled by the
rig driver alone; tested end to end against the emulator inverted (``RigEmulator(direction=-1)``,
``exo emulate-rig --inverted``).

- inverted rig, ``direction = -1``: the trial completes and tracks the force as on a normal rig;
  the frames on the bus carry the opposite sign of what the controller commanded;
- inverted rig, direction not set: the motor pays cable out whenever the controller asks it to
  wind in, and the existing checks stop it: in closed loop "motor reeled in ... of cable without
  force" (the cable take-up check: the position, in the host's convention, grows while the force
  stays under the slack threshold), in open loop "load cell and motor current disagree"; the
  cable never carries force meanwhile.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rig_harness import (
    E2E_TIMING,
    RELAXED_LIMITS,
    RELAXED_TRIAL_SAFETY,
    RELAXED_WATCHDOG_S,
    emulated_rig,
    run_on_emulated_rig,
    write_protocol,
)

from exo_cli.errors import ConfigError
from exo_cli.plant.base import (
    C_CURRENT_REF,
    C_MODE,
    C_VELOCITY_REF,
    MODE_CURRENT,
    MODE_VELOCITY,
    S_FORCE,
    S_MOTOR_CURRENT,
    S_MOTOR_POSITION,
    S_MOTOR_VELOCITY,
    new_commands,
    new_sensors,
)
from exo_cli.protocol import load_protocol
from exo_cli.rig.config import load_rig_file
from exo_cli.trial.reader import load_trial

INVERTED = "[drive]\ndirection = -1\n"
GOOD = '[can]\ninterface = "virtual"\nchannel = "c"\n[imu]\nport = "/dev/null"\n'


def test_direction_is_validated(tmp_path: Path) -> None:
    path = tmp_path / "rig.toml"
    for text, words in [
        ("[drive]\ndirection = 0\n", "drive.direction must be 1 or -1, not 0"),
        ("[drive]\ndirection = 2\n", "drive.direction must be 1 or -1, not 2"),
        ('[drive]\ndirection = "reversed"\n', "drive.direction must be an integer"),
        ("[drive]\nsign = -1\n", "drive.sign is not a known key"),
    ]:
        path.write_text(GOOD + text)
        with pytest.raises(ConfigError) as err:
            load_rig_file(path)
        assert str(err.value).startswith(str(path)) and words in str(err.value), str(err.value)
    path.write_text(GOOD)
    assert load_rig_file(path).config.drive.direction == 1  # the contract's convention by default


class _Link:
    """Stands in for DriveLink: records what RigPlant.command sends, holds what read() sees."""

    def __init__(self) -> None:
        self.sent: list[tuple[int, float, float]] = []
        self.status = (0.0, 3.0, 0.5, 1, 0)  # arrival, velocity, current, flags, echo
        self.sensors = (0.0, 42.0, 7.0)  # arrival, cable_force, position

    def send(self, mode: int, vel: float, cur: float) -> int:
        self.sent.append((mode, vel, cur))
        return 0

    def counter_lag(self, echo: int, at_s: float, inflight_s: float) -> int:
        return 0

    def watch(self, now: float) -> int:  # DriveBackend: no protocol-only faults here
        return 0

    def identity(self) -> dict[str, str]:
        return {"protocol": "exo-rig-v1"}


class _Imu:
    class parser:  # noqa: N801 - the attribute ImuReader has
        latest = (0.0, 0.1, 0.0, 0.0, 1)


@pytest.mark.parametrize("direction", [1, -1])
def test_the_driver_turns_signs_at_the_wire_and_nowhere_else(tmp_path: Path, direction: int) -> None:
    """Velocity and current change sign both ways, position on the way in; the force never; the
    bounds apply before the turn (symmetric)."""
    from exo_cli.rig.plant import RigPlant

    path = tmp_path / "rig.toml"
    path.write_text(GOOD + f"[drive]\ndirection = {direction}\n[limits]\nmax_motor_current_a = 2.0\n")
    proto = load_protocol(Path(__file__).resolve().parents[2] / "protocols" / "stoop-8s.toml")
    plant = RigPlant(load_rig_file(path), proto.body.safety, proto.body.timing)
    link = _Link()
    plant.link, plant.imu = link, _Imu()  # type: ignore[assignment]
    plant._loop_started = True
    cmd = new_commands(1)
    cmd[0, C_MODE], cmd[0, C_VELOCITY_REF] = MODE_VELOCITY, 5.0
    plant.command(cmd)
    cmd[0, C_MODE], cmd[0, C_CURRENT_REF] = MODE_CURRENT, 9.0  # above the 2 A bound
    plant.command(cmd)
    assert link.sent == [(MODE_VELOCITY, 5.0 * direction, 0.0), (MODE_CURRENT, 0.0, 2.0 * direction)]
    sensors = new_sensors(1)
    plant.read(sensors)
    row = sensors[0]
    assert (row[S_MOTOR_VELOCITY], row[S_MOTOR_CURRENT], row[S_MOTOR_POSITION]) == (
        3.0 * direction,
        0.5 * direction,
        7.0 * direction,
    )
    assert row[S_FORCE] == 42.0
    assert plant.describe()["drive_direction"] == direction


def _run(tmp_path: Path, *, emulator_direction: int, rig_extra: str, mode: str = "closed-loop") -> tuple[Any, Any]:
    tmp_path.mkdir(parents=True, exist_ok=True)
    proto_path = write_protocol(tmp_path / "p.toml", timing=E2E_TIMING, safety=RELAXED_TRIAL_SAFETY)
    if mode != "closed-loop":
        text = proto_path.read_text()
        assert 'mode = "closed-loop"' in text
        proto_path.write_text(text.replace('mode = "closed-loop"', f'mode = "{mode}"'))
    proto = load_protocol(proto_path)
    with emulated_rig(
        tmp_path,
        proto,
        proto.subject("S1"),
        limits=RELAXED_LIMITS,
        watchdog_s=RELAXED_WATCHDOG_S,
        direction=emulator_direction,
        rig_extra=rig_extra,
    ) as rig:
        result, _ = run_on_emulated_rig(rig, proto_path, "S1", tmp_path / "out")
        frames = list(rig.listener.frames)
    return result.outcomes[0], frames


#: stops that a freeze of this shared machine explains (the tests of those checks are elsewhere)
STALL_REASONS = ("no DriveStatus", "no valid IMU frame", "counter_echo lags", "implausible IMU", "changed by")


def _run_to_completion(tmp_path: Path, **kwargs: Any) -> tuple[Any, Any]:
    """``_run`` repeated (at most 3 times) while a stop is one a machine freeze explains."""
    for attempt in range(1, 4):
        outcome, frames = _run(tmp_path / f"attempt{attempt}", **kwargs)
        if outcome.status == "complete" or not any(r in outcome.reason for r in STALL_REASONS):
            break
        print(f"attempt {attempt}: {outcome.reason} (a machine stall): repeated")
    return outcome, frames


def _rmse(trial: Any) -> float:
    s = trial.signals
    inside = s["cycle"] >= 0
    return float(np.sqrt(np.mean((s["force"][inside] - s["force_ref"][inside]) ** 2)))


@pytest.mark.slow
def test_an_inverted_rig_configured_as_such_tracks_like_a_normal_one(tmp_path: Path, normal_rig_trial: Any) -> None:
    """The normal rig's trial is conftest.normal_rig_trial (the same protocol, limits, watchdog
    and seed as the inverted one here, through exo run-trial, which runs what _run does)."""
    inverted, inverted_frames = _run_to_completion(tmp_path / "inverted", emulator_direction=-1, rig_extra=INVERTED)
    assert normal_rig_trial.completed, "\n".join(normal_rig_trial.notes)
    assert inverted.status == "complete", inverted.reason
    normal_frames = normal_rig_trial.frames
    t_normal, t_inverted = load_trial(normal_rig_trial.path), load_trial(inverted.path)
    assert t_normal.status == "complete"
    rmse_normal, rmse_inverted = _rmse(t_normal), _rmse(t_inverted)
    print(f"RMSE normal rig {rmse_normal:.2f} N, inverted rig with direction = -1 {rmse_inverted:.2f} N")
    assert 0.67 <= rmse_inverted / rmse_normal <= 1.5
    assert float(t_inverted.signals["force"].max()) == pytest.approx(float(t_normal.signals["force"].max()), rel=0.15)
    # the file holds the contract's convention (winding in while the subject bends: the same
    # sign as on the normal rig); the wire holds the drive's, turned round
    for trial, frames, sign in ((t_normal, normal_frames, 1.0), (t_inverted, inverted_frames, -1.0)):
        file_vref = trial.signals["velocity_ref"][trial.signals["drive_mode"] == MODE_VELOCITY]
        wire = np.array([f.velocity_ref for f in frames if f.mode == MODE_VELOCITY])
        hi, lo = float(np.percentile(file_vref, 99)), float(np.percentile(file_vref, 1))
        assert hi > 1.0 and lo < -1.0  # the controller winds in and pays out in a cycle
        wire_hi, wire_lo = float(np.percentile(wire, 99)), float(np.percentile(wire, 1))
        if sign > 0:
            assert wire_hi == pytest.approx(hi, rel=0.2) and wire_lo == pytest.approx(lo, rel=0.2)
        else:
            assert wire_hi == pytest.approx(-lo, rel=0.2) and wire_lo == pytest.approx(-hi, rel=0.2)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("mode", "reason"),
    [("closed-loop", "of cable without force"), ("open-loop", "load cell and motor current disagree")],
)
def test_an_inverted_rig_without_direction_is_stopped(tmp_path: Path, mode: str, reason: str) -> None:
    outcome, frames = _run_to_completion(tmp_path, emulator_direction=-1, rig_extra="", mode=mode)
    assert outcome.status == "aborted" and reason in outcome.reason, outcome.reason
    trial = load_trial(outcome.path)
    assert trial.status == "aborted" and reason in str(trial.attrs["abort_reason"])
    assert any(reason in e.message for e in trial.events)
    # the wrong direction pays cable out: the person never feels the assistance meanwhile
    assert float(trial.signals["force"].max()) < 20.0
    # and the stop ends with mode 0 on the bus
    assert frames[-1].mode == 0
    stop_tick = next(e.tick for e in trial.events if reason in e.message)
    print(f"inverted rig, no direction, {mode}: stopped {stop_tick} ticks into the trial: {outcome.reason}")


def test_the_emulator_direction_is_checked_and_offered_on_the_command_line() -> None:
    import can
    from typer.testing import CliRunner

    from exo_cli.cli.main import app
    from exo_cli.rig.emulator import RigEmulator

    proto = load_protocol(Path(__file__).resolve().parents[2] / "protocols" / "stoop-8s.toml")
    bus = can.Bus(interface="virtual", channel="direction-check")
    try:
        with pytest.raises(ValueError, match="direction must be 1 or -1"):
            RigEmulator(bus, proto, proto.subject("S1"), direction=0)
    finally:
        bus.shutdown()
    res = CliRunner().invoke(app, ["emulate-rig", "--help"], env={"COLUMNS": "200"})
    assert "--inverted" in res.output and "direction = -1" in res.output
