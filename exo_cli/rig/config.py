"""The rig configuration file (TOML), validated on load.

The keys ``[can]``, ``[imu]`` and ``[limits]`` are fixed by ``design/rig-interface.md`` ("The rig
configuration file"); the optional keys added here have defaults and say why. Every problem is
one sentence naming the file and the key (:class:`~exo_cli.errors.ConfigError`, exit status 2).

The rig's ``[limits]`` never loosen the protocol's ``[safety]``: :func:`merged_safety` takes the
stricter of the two for every limit both name (``design/rig-interface.md``: "never disabled
silently").
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from exo_cli.config import from_mapping, param, read_toml, to_dict
from exo_cli.errors import ConfigError
from exo_cli.protocol.schema import SafetyConfig
from exo_cli.rig.daq import LoadCellConfig, check_load_cell_dbc
from exo_cli.rig.drives.config import Cia402Config, OdriveConfig, check_files

NOMINAL_MOTOR_SPEED_RAD_S = 1500 * 2 * math.pi / 60  #: [P] 1500 rpm (design/plant.md)


def _required(doc: str, *, unit: str = "") -> Any:
    """A field the rig file must give (no default: a rig is not guessed)."""
    return dataclasses.field(metadata={"source": doc, "unit": unit, "doc": doc})


@dataclass(frozen=True)
class CanConfig:
    """``[can]``: how this host reaches the drive (rig-interface.md, "CAN bus")."""

    interface: str = _required("any python-can interface name (socketcan, pcan, virtual, ...)")
    channel: str = _required("the interface's channel (can0, PCAN_USBBUS1, a virtual channel name)")
    bitrate: int = param(1_000_000, "rig-interface.md: classic CAN at 1 Mbit/s", unit="bit/s", ge=10_000, le=1_000_000)

    def __post_init__(self) -> None:
        if not self.interface:
            raise ConfigError("can.interface must not be empty")
        if not self.channel:
            raise ConfigError("can.channel must not be empty")


@dataclass(frozen=True)
class ImuConfig:
    """``[imu]``: the trunk IMU's serial line (rig-interface.md, "IMU serial line")."""

    port: str = _required("any port pyserial opens (/dev/ttyUSB0, a pseudo-terminal, a pyserial URL)")
    baudrate: int = param(921_600, "rig-interface.md: 921600 baud by default", unit="baud", ge=1200, le=12_000_000)
    rate_hz: float = param(
        500.0, "rig-interface.md: the IMU streams at 500 Hz by default, up to 1 kHz", unit="Hz", ge=50, le=1000
    )

    def __post_init__(self) -> None:
        if not self.port:
            raise ConfigError("imu.port must not be empty")


@dataclass(frozen=True)
class LimitsConfig:
    """``[limits]``: the rig's hard limits and timeouts (rig-interface.md, "Timeouts the host
    enforces"). A limit can be made stricter here, never looser than the protocol's."""

    max_force_n: float = param(250.0, "rig-interface.md: hard limit on measured cable force", unit="N", gt=0, le=1500)
    drive_timeout_s: float = param(
        0.010, "rig-interface.md: no DriveStatus for 10 ms -> safety stop", unit="s", gt=0, le=0.1
    )
    imu_timeout_s: float = param(
        0.020, "rig-interface.md: no valid IMU frame for 20 ms -> safety stop", unit="s", gt=0, le=0.2
    )
    max_motor_velocity_rad_s: float = param(
        NOMINAL_MOTOR_SPEED_RAD_S,
        "host-side clamp of every velocity_ref sent: the motor's nominal 1500 rpm [P], 0.22 m/s of cable",
        unit="rad/s",
        gt=0,
        le=2 * NOMINAL_MOTOR_SPEED_RAD_S,
    )
    max_motor_current_a: float = param(
        5.0,
        "[E] host-side clamp of every current_ref sent: about 3x the 1.5 A that 200 N needs at the "
        "exo end (design/plant.md), far under the 15-22 A peak that could pull past 1500 N",
        unit="A",
        gt=0,
        le=22,
    )
    startup_timeout_s: float = param(
        0.5, "the drive must answer and the IMU stream within this at start-up", unit="s", gt=0, le=10
    )


@dataclass(frozen=True)
class DriveConfig:
    """``[drive]``: how this rig's drive is wired. rig-interface.md ("Directions"): positive
    ``velocity_ref``, ``velocity``, ``current_ref`` and ``current`` wind cable onto the pulley
    (raise the tension); "a rig wired the other way round is configured in the rig file, never by
    changing the controller"."""

    direction: int = param(
        1,
        "rig-interface.md Directions: +1 the drive's positive shaft direction winds cable in (the "
        "contract); -1 it pays cable out, and the host negates velocity_ref, current_ref, velocity, "
        "current and position at the wire (cable_force keeps its sign: positive in tension)",
        unit="1",
    )

    protocol: Literal["exo-rig-v1", "cia402", "odrive-cansimple"] = param(
        "exo-rig-v1",
        "design/drives.md: the drive's protocol; exo-rig-v1 = the paper's board (rig-interface.md)",
    )
    cia402: Cia402Config | None = param(None, 'design/drives.md: the CiA 402 drive (protocol = "cia402")')
    odrive: OdriveConfig | None = param(None, 'design/drives.md: the ODrive (protocol = "odrive-cansimple")')

    def __post_init__(self) -> None:
        if self.direction not in (1, -1):
            raise ConfigError(f"drive.direction must be 1 or -1, not {self.direction}")
        if self.protocol == "cia402" and self.cia402 is None:
            raise ConfigError('drive.cia402 is missing: protocol "cia402" needs its node_id and eds')
        if self.protocol == "odrive-cansimple" and self.odrive is None:
            object.__setattr__(self, "odrive", OdriveConfig())
        for name, wanted in (("cia402", "cia402"), ("odrive", "odrive-cansimple")):
            if getattr(self, name) is not None and self.protocol != wanted:
                raise ConfigError(f'drive.{name} is given but drive.protocol is "{self.protocol}"')


@dataclass(frozen=True)
class RealtimeConfig:
    """``[realtime]``: the scheduling of the control loop's thread (issue 13). Applied to that
    thread alone while the loop runs (``exo_cli.run.realtime``); where the system refuses, the
    trial runs without it, one line says so, and ``/timing`` records what was applied."""

    priority: int = param(
        80,
        "SCHED_FIFO priority of the loop thread, 0 = normal scheduling; 80 is cyclictest's usual "
        "measuring priority (rt-tests), above the normal tasks and below the kernel's top watchdogs",
        unit="1",
        ge=0,
        le=99,
    )
    cpu: int = param(
        -1,
        "the CPU the loop thread is pinned to (the writer process and the other threads are moved "
        "off it); -1 = any. Best an isolated CPU (isolcpus=, nohz_full=) on the lab PC",
        unit="1",
        ge=-1,
        le=4095,
    )
    lock_memory: bool = param(
        True,
        "mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) while the loop runs: what the process has "
        "touched stays in memory, no page faults to disk in a tick",
    )
    cpu_dma_latency_us: int = param(
        0,
        "the CPU wake-up latency the loop asks of the kernel while it runs (/dev/cpu_dma_latency, "
        "PM QoS): 0 keeps the idle CPUs out of sleep states that take long to leave, as cyclictest does "
        "by default (rt-tests; it costs power while the trial runs); -1 = leave it to the system",
        unit="us",
        ge=-1,
        le=2_000_000_000,
    )


@dataclass(frozen=True)
class StreamEntry:
    """``[[streams]]``: an LSL stream recorded with every trial on this rig (design/emg.md: EMG, a
    force plate, motion capture), by ``name``, ``type`` or both (both must match)."""

    name: str = param("", "design/emg.md: the LSL stream's name (StreamInfo.name)")
    type: str = param("", "design/emg.md: the LSL stream's content type (StreamInfo.type, e.g. EMG)")
    required: bool = param(
        False, "design/emg.md: true = a trial does not start without it (the drive is never enabled)"
    )
    group: str = param("", "its group /streams/<group> (default: emg for the montage's EMG, else the stream's name)")

    def __post_init__(self) -> None:
        if not (self.name or self.type):
            raise ConfigError("a [[streams]] entry needs a name, a type or both")
        if self.group and ("/" in self.group or self.group in (".", "..")):
            raise ConfigError(f"streams.group {self.group!r} cannot name an HDF5 group")


@dataclass(frozen=True)
class RigConfig:
    """A whole rig file."""

    can: CanConfig
    imu: ImuConfig
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    load_cell: LoadCellConfig = field(default_factory=LoadCellConfig)
    drive: DriveConfig = field(default_factory=DriveConfig)
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    streams: tuple[StreamEntry, ...] = param((), "LSL streams recorded with every trial (exo_cli.stream.record)")


@dataclass(frozen=True)
class RigFile:
    """A loaded rig file: where it came from, its text and its validated contents."""

    path: Path
    text: str
    config: RigConfig

    def describe(self) -> dict[str, Any]:
        return {"rig_file": str(self.path), "rig_toml": self.text, **to_dict(self.config)}


def load_rig_file(path: str | Path) -> RigFile:
    """Read and validate a rig file; one sentence naming the file and the key for any problem."""
    path = Path(path)
    data, text = read_toml(path, "rig")
    config = from_mapping(RigConfig, data, source=str(path))
    check_files(config.drive.cia402, config.drive.odrive, path.parent, str(path))
    if config.load_cell.source == "cia402" and config.drive.protocol != "cia402":
        raise ConfigError(f'{path}: load_cell.source "cia402" needs drive.protocol = "cia402".')
    if config.load_cell.source == "can":
        check_load_cell_dbc(config.load_cell, path.parent, str(path))
        if config.drive.protocol == "exo-rig-v1":
            raise ConfigError(
                f'{path}: load_cell.source "can" is for the other drive protocols; exo-rig-v1 reports the '
                'load cell in DriveSensors (source = "drive").'
            )
    if config.load_cell.source == "drive" and config.drive.protocol == "odrive-cansimple":
        raise ConfigError(
            f'{path}: load_cell.source: an ODrive reports no load cell; use "can" (an amplifier\'s frame in a DBC) '
            'or "nidaqmx".'
        )
    if config.load_cell.source == "drive" and config.drive.protocol == "cia402":
        raise ConfigError(
            f'{path}: load_cell.source: on a CiA 402 rig it is "cia402" (an analogue input object of the drive), '
            '"can" or "nidaqmx".'
        )
    return RigFile(path=path, text=text, config=config)


def merged_safety(protocol: SafetyConfig, rig: LimitsConfig, *, source: str) -> SafetyConfig:
    """The protocol's safety limits made stricter by the rig file's: the smaller hard force
    limit and the shorter timeouts. A protocol whose force reference clamp exceeds the merged
    hard limit is refused (the controller would ask for forces the rig forbids) rather than
    clamped behind the user's back."""
    max_force_n = min(protocol.max_force_n, rig.max_force_n)
    if protocol.force_ref_limit_n > max_force_n:
        raise ConfigError(
            f"{source}: limits.max_force_n ({rig.max_force_n:g} N) is below the protocol's "
            f"safety.force_ref_limit_n ({protocol.force_ref_limit_n:g} N); lower the protocol's "
            "reference clamp or raise the rig's hard limit."
        )
    return dataclasses.replace(
        protocol,
        max_force_n=max_force_n,
        drive_timeout_s=min(protocol.drive_timeout_s, rig.drive_timeout_s),
        imu_timeout_s=min(protocol.imu_timeout_s, rig.imu_timeout_s),
    )
