"""The rig emulator speaks design/rig-interface.md: one DriveStatus and one DriveSensors per
DriveCommand, counter_echo, the 20 ms command watchdog and the re-arm sequence (mode 0, then 1
or 2), faults that disable the drive, IMU frames at the IMU rate on a pseudo-terminal."""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from exo_cli.plant.base import FLAG_ENABLED, FLAG_FAULT, FLAG_WATCHDOG
from exo_cli.protocol import load_protocol

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"


class Host:
    """A bare host: a DriveLink and an IMU reader, driven by hand."""

    def __init__(self, channel: str, imu_port: str) -> None:
        import can

        from exo_cli.rig.drive import DriveLink
        from exo_cli.rig.imu import ImuReader, open_serial

        self.link = DriveLink(can.Bus(interface="virtual", channel=channel))
        self.link.start()
        self.imu = ImuReader(open_serial(imu_port, 921600))
        self.imu.start()

    def command(self, mode: int, vel: float = 0.0, cur: float = 0.0, wait_s: float = 0.05) -> tuple:
        n = self.link.received["status"]
        c = self.link.send(mode, vel, cur)
        deadline = time.perf_counter() + wait_s
        while self.link.received["status"] == n and time.perf_counter() < deadline:
            time.sleep(0.0002)
        st = self.link.status
        assert st is not None and st[4] == c, "no DriveStatus echoing the command"
        return st

    def close(self) -> None:
        self.link.close()
        self.imu.close()


@pytest.fixture
def rig() -> Iterator[tuple]:
    import can

    from exo_cli.rig.emulator import RigEmulator

    proto = load_protocol(PROTOCOL)
    channel = f"emu-{uuid.uuid4().hex[:8]}"
    emu = RigEmulator(can.Bus(interface="virtual", channel=channel), proto, proto.subject("S1"), own_bus=True)
    emu.start()
    host = Host(channel, emu.imu_port)
    yield emu, host
    host.close()
    emu.close()


def test_one_status_and_one_sensors_frame_per_command(rig) -> None:
    emu, host = rig
    for _ in range(20):
        host.command(0)
    time.sleep(0.01)
    assert host.link.received["status"] == 20 and host.link.received["sensors"] == 20
    assert emu.stats.commands == 20 and emu.stats.replies == 20


def test_power_up_needs_the_rearm_sequence(rig) -> None:
    emu, host = rig
    st = host.command(1, 5.0)  # no mode 0 yet: the drive stays disabled
    assert not st[3] & FLAG_ENABLED and st[3] & FLAG_WATCHDOG
    assert emu._cmd[0] == 0
    st = enable(host, 5.0)  # re-arm: mode 0, then mode 1 enables
    assert st[3] & FLAG_ENABLED and not st[3] & FLAG_WATCHDOG


def enable(host: Host, vel: float = 20.0) -> tuple:
    """Mode 0, then mode 1 until the drive reports enabled (re-arming again if this machine
    froze for longer than the watchdog meanwhile)."""
    deadline = time.perf_counter() + 2.0
    host.command(0)
    while time.perf_counter() < deadline:
        st = host.command(1, vel)
        if st[3] & FLAG_ENABLED:
            return st
        if st[3] & FLAG_WATCHDOG:
            host.command(0)
        time.sleep(0.001)
    raise AssertionError("the drive never enabled")


def test_command_watchdog_trips_after_20_ms_and_needs_rearming(rig) -> None:
    emu, host = rig
    enable(host)
    trips = emu.stats.watchdog_trips
    time.sleep(0.060)  # silence: more than the 20 ms watchdog (rig-interface.md)
    assert emu.stats.watchdog_trips > trips
    st = host.command(1, 20.0)
    assert st[3] & FLAG_WATCHDOG and not st[3] & FLAG_ENABLED
    time.sleep(0.005)
    st = host.command(1, 20.0)  # mode 1 alone does not re-enable it
    assert not st[3] & FLAG_ENABLED and emu._cmd[0] == 0
    st = host.command(0)  # mode 0 clears the trip ...
    assert not st[3] & FLAG_WATCHDOG
    assert enable(host)[3] & FLAG_ENABLED  # ... and mode 1 enables again


def test_fault_flag_disables_until_cleared_and_rearmed(rig) -> None:
    emu, host = rig
    enable(host, 10.0)
    emu.inject("fault_flag", flags=FLAG_FAULT)
    time.sleep(0.003)
    st = host.command(1, 10.0)
    assert st[3] & FLAG_FAULT and not st[3] & FLAG_ENABLED
    host.command(0)
    st = host.command(1, 10.0)
    assert st[3] & FLAG_FAULT and not st[3] & FLAG_ENABLED  # still faulted: mode 0 does not clear it
    emu.clear("fault_flag")
    st = enable(host, 10.0)
    assert not st[3] & FLAG_FAULT and st[3] & FLAG_ENABLED


def test_ignore_commands_freezes_the_echo(rig) -> None:
    emu, host = rig
    c0 = host.command(0)[4]
    emu.inject("ignore_commands")
    for _ in range(5):
        host.link.send(0, 0.0, 0.0)
        time.sleep(0.002)
    assert host.link.status is not None and host.link.status[4] == c0  # answers, echo stays
    emu.clear("ignore_commands")
    assert host.command(0)[4] == host.link.counter


def test_imu_streams_at_its_rate_and_follows_the_subject(rig) -> None:
    _emu, host = rig
    time.sleep(0.05)
    n0, t0 = host.imu.parser.frames, time.perf_counter()
    time.sleep(0.5)
    rate = (host.imu.parser.frames - n0) / (time.perf_counter() - t0)
    assert 300 < rate < 700  # 500 Hz (rig-interface.md default), loosely: the machine may stall
    p = host.imu.parser
    assert p.bad_crc == 0 and p.lost == 0
    assert p.latest is not None and abs(p.latest[1]) < 0.2  # upright before the session


def test_faults_on_the_imu_line(rig) -> None:
    emu, host = rig
    time.sleep(0.02)
    p = host.imu.parser
    for fault, counter in (("imu_bad_crc", "bad_crc"), ("imu_garbage", "garbage_bytes"), ("imu_freeze", "duplicates")):
        before = p.stats()[counter]
        emu.inject(fault)
        time.sleep(0.05)
        emu.clear(fault)
        assert p.stats()[counter] > before, fault
