"""The emulated rig's delays are the configured ones: an emulator stepped by hand in the order
the host and its physics thread interleave (no threads, a fake clock, a bus that only collects
frames) shows the host the same motor velocity, tick for tick, as the simulated plant with the
protocol's delays, in both phases of the physics tick against the host's tick."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from exo_cli.plant.base import C_MODE, C_VELOCITY_REF, S_MOTOR_VELOCITY, new_commands, new_sensors
from exo_cli.plant.sim.plant import SimElement, SimPlant
from exo_cli.protocol import load_protocol
from exo_cli.rig.emulator import RigEmulator, emulated_drive_delays, inherent_link_delays

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"
TICK_S = 0.001


class CollectingBus:
    """Keeps what the emulator sends; receives nothing (the test calls the emulator itself)."""

    def __init__(self) -> None:
        self.sent: list[Any] = []

    def send(self, msg: Any) -> None:
        self.sent.append(msg)

    def recv(self, timeout: float | None = None) -> None:
        return None

    def shutdown(self) -> None:
        pass


def _velocity_ref(n: int) -> float:
    """Steps a few ticks apart, so that a delay of one tick changes what the host sees."""
    return 0.0 if n < 20 else (30.0 if (n // 17) % 2 else -10.0)


def _protocol(can_delay_s: float, sensor_delay_s: float) -> Any:
    proto = load_protocol(PROTOCOL)
    params = proto.sim_params["S1"]
    drive = replace(params.drive, can_delay_s=can_delay_s, sensor_delay_s=sensor_delay_s)
    return replace(proto, sim_params={**proto.sim_params, "S1": replace(params, drive=drive)})


def emulated_host_velocity(proto: Any, ticks: int, physics_before_send: bool) -> np.ndarray:
    """What the host reads as motor velocity at each tick after its first enable, the emulator
    stepped by hand: each host tick drains the latest reply, then sends one command (answered
    at once); the physics tick runs after the send or, the other phase, between drain and send."""
    bus = CollectingBus()
    emu = RigEmulator(bus, proto, proto.subject("S1"))
    status_id = emu.db.status.frame_id
    decode = emu._status_codec.decode
    iv = emu._status_codec.names.index("velocity")
    seen: list[float] = []
    wall = 0
    try:
        for n in range(-3, ticks):  # three mode-0 ticks re-arm the drive, then velocity mode
            now = 1.0 + (n + 3) * TICK_S
            replies = [m for m in bus.sent if m.arbitration_id == status_id]
            if n >= 0:
                seen.append(float(decode(replies[-1].data)[iv]) if replies else 0.0)
            if physics_before_send:
                wall += 1
                emu._physics_tick(now + 0.0002, wall)
            mode, vel = (0, 0.0) if n < 0 else (1, _velocity_ref(n))
            emu._on_command(now + 0.0001, mode, vel, 0.0, (n + 3) & 0xFF)
            emu._reply()
            if not physics_before_send:
                wall += 1
                emu._physics_tick(now + 0.0005, wall)
    finally:
        emu.close()
    return np.asarray(seen)


def simulated_host_velocity(proto: Any, ticks: int) -> np.ndarray:
    """The same commands on the simulated plant with the protocol's delays, from the end of the
    tare (where the emulator's subject is at the first enable)."""
    timing = proto.body.timing
    element = SimElement(params=proto.sim_params["S1"], motion=proto.subject("S1").motion, seed=0, subject_index=0)
    sim = SimPlant([element], timing)
    cmd, sens = new_commands(1), new_sensors(1)
    for _ in range(int(round(timing.tare_s * timing.rate_hz))):
        sim.command(cmd)
        sim.advance()
    seen = []
    for n in range(ticks):
        sim.read(sens)
        seen.append(round(float(sens[0, S_MOTOR_VELOCITY]), 3))  # the DBC's 0.001 rad/s
        cmd[0, C_MODE] = 1
        cmd[0, C_VELOCITY_REF] = _velocity_ref(n)
        sim.command(cmd)
        sim.advance()
    return np.asarray(seen)


@pytest.mark.parametrize("physics_before_send", [False, True], ids=["physics-after-send", "physics-in-compute"])
@pytest.mark.parametrize(("can_delay_s", "sensor_delay_s"), [(0.0015, 0.001), (0.002, 0.002), (0.0005, 0.003)])
def test_the_host_sees_the_simulated_plant_tick_for_tick(
    can_delay_s: float, sensor_delay_s: float, physics_before_send: bool
) -> None:
    proto = _protocol(can_delay_s, sensor_delay_s)
    ticks = 200
    rig = emulated_host_velocity(proto, ticks, physics_before_send)
    sim = simulated_host_velocity(proto, ticks)
    assert np.ptp(sim) > 20.0  # the steps moved the motor
    # the subject stands still through these ticks, so the phase of the physics tick changes
    # nothing: a tick of delay too many or too few shows as a difference of several rad/s
    assert np.max(np.abs(rig - sim)) < 0.002, np.flatnonzero(np.abs(rig - sim) >= 0.002)[:5]


def _lag_ticks(rig: np.ndarray, sim: np.ndarray) -> float:
    """The shift (ticks, to a fiftieth) of ``sim`` that matches ``rig`` best (least squares)."""
    k = np.arange(len(sim), dtype=float)
    shifts = np.linspace(-2.0, 2.0, 201)
    err = [float(np.sum((rig[40:-40] - np.interp(k - d, k, sim)[40:-40]) ** 2)) for d in shifts]
    return float(shifts[int(np.argmin(err))])


@pytest.mark.parametrize(("can_delay_s", "sensor_delay_s"), [(0.0015, 0.0015), (0.002, 0.0005), (0.001, 0.0025)])
def test_fractional_sensor_delays_keep_the_round_trip(can_delay_s: float, sensor_delay_s: float) -> None:
    """A fraction of a tick on the sensor side goes to the command side (the emulated link
    delivers whole samples): the same round trip, though not the same numbers to the LSB (the
    simulated plant interpolates its readings between ticks)."""
    proto = _protocol(can_delay_s, sensor_delay_s)
    sim = simulated_host_velocity(proto, 200)
    for phase in (False, True):
        assert abs(_lag_ticks(emulated_host_velocity(proto, 200, phase), sim)) <= 0.1


def test_a_tick_of_error_shows() -> None:
    """The comparison above can fail: an emulator one tick slow shows as the wrong velocities."""
    proto = _protocol(0.0015, 0.0015)
    slow = _protocol(0.0025, 0.0015)
    rig = emulated_host_velocity(slow, 200, False)
    sim = simulated_host_velocity(proto, 200)
    assert np.max(np.abs(rig - sim)) > 1.0
    assert _lag_ticks(rig, sim) == pytest.approx(1.0, abs=0.1)


def test_inherent_delays_come_from_the_tick() -> None:
    assert inherent_link_delays(0.001) == (0.0, 0.001)
    assert inherent_link_delays(0.002) == (0.0, 0.002)
    # the sensor side keeps whole ticks (a real link does not interpolate), the command side the
    # rest; the round trip is the configured one less the inherent tick
    assert emulated_drive_delays(0.0015, 0.0015, 0.001) == pytest.approx((0.002, 0.0))
    assert emulated_drive_delays(0.0015, 0.0025, 0.001) == pytest.approx((0.002, 0.001))
    assert emulated_drive_delays(0.002, 0.0005, 0.001) == pytest.approx((0.0015, 0.0))
    for c, s in [(0.0015, 0.0015), (0.0007, 0.0031), (0.004, 0.0012)]:
        cmd, sensor = emulated_drive_delays(c, s, 0.001)
        assert cmd + sensor == pytest.approx(c + s - 0.001)
        assert sensor / 0.001 == pytest.approx(round(sensor / 0.001))
    # a round trip shorter than the tick structure allows: the fastest the emulator can be
    assert emulated_drive_delays(0.0003, 0.0004, 0.001) == pytest.approx((0.0, 0.0))
