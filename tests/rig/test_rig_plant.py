"""RigPlant against the emulator: start-up checks with one clear sentence each, every command
bounded, the drive fed mode 0 until the loop takes over, and a stop that keeps sending mode 0
for at least 100 ms before the bus and the port close."""

from __future__ import annotations

import itertools
import math
import time
from pathlib import Path

import numpy as np
import pytest
from rig_harness import BASE_PROTOCOL, emulated_rig, write_rig_file

from exo_cli.errors import ExoError
from exo_cli.plant.base import (
    C_CURRENT_REF,
    C_MODE,
    C_VELOCITY_REF,
    S_DRIVE_AGE,
    S_IMU_AGE,
    S_TRUNK_ANGLE,
    new_commands,
    new_sensors,
)
from exo_cli.protocol import load_protocol
from exo_cli.rig.session import open_rig_plant

PROTO = load_protocol(BASE_PROTOCOL)
SUBJ = PROTO.subject("S1")


def frames_after(listener, t0: float) -> list:
    return [f for f in list(listener.frames) if f.t >= t0]


def test_drive_that_does_not_answer(tmp_path: Path) -> None:
    import can

    from exo_cli.rig.emulator import PtyLink

    pty = PtyLink()
    bus = can.Bus(interface="virtual", channel="nobody-here")  # keeps the channel alive, silent
    try:
        rig = write_rig_file(tmp_path / "rig.toml", "nobody-here", pty.port, {"startup_timeout_s": 0.2})
        t0 = time.perf_counter()
        with pytest.raises(ExoError) as err:
            open_rig_plant(rig, PROTO, SUBJ)
        assert time.perf_counter() - t0 < 1.0
        assert str(err.value) == (
            f"{rig}: the drive did not answer on virtual channel nobody-here within 0.2 s "
            "(no DriveStatus 0x281 to DriveCommand 0x200 mode 0)."
        )
    finally:
        bus.shutdown()
        pty.close()


@pytest.mark.parametrize(
    ("fault", "options", "words"),
    [
        ("imu_garbage", {}, "the IMU sent no valid frames on"),
        ("imu_bad_crc", {}, "frames with a bad CRC: check imu.baudrate"),
        ("fault_flag", {"flags": 2}, "the drive reports a fault at start-up (flags 0x"),
        ("ignore_commands", {}, "the drive does not echo the command counter"),
        ("sensors_silent", {}, "sent no DriveSensors 0x282 (the load cell)"),
    ],
)
def test_start_up_checks(tmp_path: Path, fault: str, options: dict, words: str) -> None:
    with emulated_rig(tmp_path, PROTO, SUBJ, limits={"startup_timeout_s": 0.2}) as rig:
        rig.emulator.inject(fault, **options)
        with pytest.raises(ExoError) as err:
            open_rig_plant(rig.rig_path, PROTO, SUBJ)
        msg = str(err.value)
        assert msg.startswith(str(rig.rig_path)) and words in msg and "\n" not in msg, msg
        time.sleep(0.05)
        assert rig.listener.frames[-1].mode == 0  # whatever failed, the last word was mode 0


@pytest.fixture
def open_rig(tmp_path: Path):
    with emulated_rig(tmp_path, PROTO, SUBJ, watchdog_s=0.2) as rig:
        plant = open_rig_plant(rig.rig_path, PROTO, SUBJ)
        try:
            yield rig, plant
        finally:
            plant.close()


def test_keepalive_feeds_the_drive_until_the_loop_commands(open_rig, stall_probe) -> None:
    rig, plant = open_rig
    t0 = time.perf_counter()
    time.sleep(0.2)  # the loop has not started: the keep-alive sends mode 0
    got = frames_after(rig.listener, t0)
    assert len(got) > 100 and all(f.mode == 0 for f in got)
    counters = [f.counter for f in got]
    assert all((b - a) & 0xFF == 1 for a, b in itertools.pairwise(counters))  # +1 mod 256
    t_start = time.perf_counter()
    plant.start()
    sensors = new_sensors(1)
    plant.read(sensors)
    fresh = 0.05 + stall_probe.longest(t_start - 0.05, time.perf_counter())  # unless the machine froze
    assert sensors[0, S_DRIVE_AGE] < fresh and sensors[0, S_IMU_AGE] < fresh
    assert abs(sensors[0, S_TRUNK_ANGLE]) < 0.2  # radians, the subject upright


def test_every_command_is_bounded(open_rig) -> None:
    rig, plant = open_rig
    plant.start()
    cmd = new_commands(1)

    def send(mode: float, vel: float = 0.0, cur: float = 0.0):
        cmd[0, C_MODE], cmd[0, C_VELOCITY_REF], cmd[0, C_CURRENT_REF] = mode, vel, cur
        t = time.perf_counter()
        plant.command(cmd)
        deadline = t + 0.5
        while time.perf_counter() < deadline:
            got = [f for f in frames_after(rig.listener, t) if f.counter == plant.link.counter]
            if got:
                return got[0]
            time.sleep(0.0005)
        raise AssertionError("frame not seen")

    vmax = plant.limits.max_motor_velocity_rad_s
    imax = plant.limits.max_motor_current_a
    assert send(0).mode == 0
    f = send(1, 1e4, 3.0)
    assert f.mode == 1 and f.velocity_ref == pytest.approx(vmax, abs=1e-3) and f.current_ref == 0.0
    assert send(1, -1e4).velocity_ref == pytest.approx(-vmax, abs=1e-3)
    f = send(2, 50.0, 100.0)  # mode 2: only the current counts, clamped to max_motor_current_a
    assert f.mode == 2 and f.current_ref == pytest.approx(imax) and f.velocity_ref == 0.0
    assert send(2, 0.0, -100.0).current_ref == pytest.approx(-imax)
    assert plant.bad_commands == 0
    f = send(1, math.nan)  # a non-finite reference: mode 0, and the stop latches
    assert f.mode == 0 and plant.bad_commands == 1
    assert send(1, 5.0).mode == 0  # latched: mode 0 whatever the loop asks
    assert send(2, 0.0, 1.0).mode == 0


def test_an_unknown_mode_sends_mode_0(open_rig) -> None:
    rig, plant = open_rig
    plant.start()
    cmd = new_commands(1)
    cmd[0, C_MODE] = 3
    t = time.perf_counter()
    plant.command(cmd)
    time.sleep(0.02)
    got = frames_after(rig.listener, t)
    assert got and all(f.mode == 0 for f in got) and plant.bad_commands == 1


def test_safe_stop_then_close_holds_mode_0_for_100_ms(open_rig, stall_probe) -> None:
    rig, plant = open_rig
    plant.start()
    cmd = new_commands(1)
    cmd[0, C_MODE], cmd[0, C_VELOCITY_REF] = 1, 2.0
    for _ in range(20):
        plant.command(cmd)
        time.sleep(0.001)
    t_stop = time.perf_counter()
    plant.safe_stop()
    plant.close()
    t_closed = time.perf_counter()
    assert t_closed - t_stop >= 0.1
    time.sleep(0.05)
    after = frames_after(rig.listener, t_stop)
    assert after and all(f.mode == 0 for f in after)
    span, count = rig.listener.hold_after(t_stop, plant)
    # the keep-alive aims at 1 kHz (a loaded machine's sleep overshoot and the threads of this
    # process make it 200-900 Hz here): what matters is no gap the drive's 20 ms watchdog
    # would notice, unless the machine itself froze
    times = sorted(plant.link.send_times[f.counter] for f in after)
    gap = max(b - a for a, b in itertools.pairwise(times))
    assert span >= 0.1 and count >= 20 and gap < 0.02 + stall_probe.longest(t_stop, t_closed)
    assert not frames_after(rig.listener, t_closed + 0.01)  # the bus is closed: silence
    plant.safe_stop()  # callable again after close, never raises
    plant.close()


def test_read_fills_si_units_and_ages(open_rig, stall_probe) -> None:
    rig, plant = open_rig
    plant.start()
    s = new_sensors(1)
    cmd = new_commands(1)
    for _ in range(5):
        plant.command(cmd)
        time.sleep(0.001)
    plant.read(s)
    assert np.all(np.isfinite(s))
    fresh = 0.05 + stall_probe.longest(time.perf_counter() - 0.1, time.perf_counter())
    assert 0 <= s[0, S_DRIVE_AGE] < fresh and 0 <= s[0, S_IMU_AGE] < fresh
    rig.emulator.inject("imu_stop")
    time.sleep(0.05)
    plant.read(s)
    assert s[0, S_IMU_AGE] >= 0.04  # age = now - last valid arrival


def test_prefetch_receives_the_inputs_and_read_at_the_deadline_only_copies_them(open_rig, stall_probe) -> None:
    """The real-time clock calls prefetch as it wakes: it drains the bus and the IMU port. read at
    the deadline then receives nothing when the reply to the last command is in; drains the bus
    again when it was not (the drive silent); drains both when no prefetch came first."""
    rig, plant = open_rig
    plant.start()
    link, imu = plant.link, plant.imu
    recvs: list[float | None] = []
    imu_polls: list[int] = []
    recv, poll = link.bus.recv, imu.poll

    def counting_recv(timeout: float | None = None) -> object:
        recvs.append(timeout)
        return recv(timeout)

    def counting_poll() -> int:
        imu_polls.append(1)
        return poll()

    link.bus.recv = counting_recv
    imu.poll = counting_poll
    s, cmd = new_sensors(1), new_commands(1)
    for _ in range(5):  # the emulator answers within a few ms unless the machine froze
        plant.command(cmd)
        time.sleep(0.05)
        plant.prefetch()
        if link.reply_in:
            break
    assert link.reply_in and recvs and imu_polls
    n, m = len(recvs), len(imu_polls)
    plant.read(s)
    assert (len(recvs), len(imu_polls)) == (n, m)  # nothing received at the deadline
    fresh = 0.1 + stall_probe.longest(time.perf_counter() - 0.2, time.perf_counter())
    assert np.all(np.isfinite(s)) and 0 <= s[0, S_DRIVE_AGE] < fresh and 0 <= s[0, S_IMU_AGE] < fresh

    rig.emulator.inject("drive_silent")
    time.sleep(0.02)
    plant.command(cmd)
    time.sleep(0.02)
    plant.prefetch()
    assert not link.reply_in
    n, m = len(recvs), len(imu_polls)
    plant.read(s)
    assert len(recvs) > n and len(imu_polls) == m  # the bus looked at again, the IMU not

    n, m = len(recvs), len(imu_polls)
    plant.read(s)  # no prefetch since the last read
    assert len(recvs) > n and len(imu_polls) == m + 1
