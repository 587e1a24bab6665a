"""``[drive.cia402]`` and ``[drive.odrive]`` of the rig file (``design/drives.md``, "The rig file").

Validated with the rest of the rig file: an unknown key, a value out of range, a node id out of
its protocol's range, or an object that is not ``0xINDEX`` / ``0xINDEX:SUB`` is one sentence
naming the key (:class:`~exo_cli.errors.ConfigError`, exit status 2); a missing EDS or DCF file
is named by :func:`check_files`, which :func:`exo_cli.rig.config.load_rig_file` calls with the
rig file's folder (the paths are relative to it).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from exo_cli.config import param
from exo_cli.errors import ConfigError

PROTOCOLS = ("exo-rig-v1", "cia402", "odrive-cansimple")
_OBJECT = re.compile(r"^0x([0-9A-Fa-f]{4})(?::(0x[0-9A-Fa-f]{1,2}|[0-9]{1,3}))?$")


def parse_object(text: str, where: str) -> tuple[int, int]:
    """``"0x6078"`` -> (0x6078, 0); ``"0x30D1:2"`` or ``"0x30D1:0x02"`` -> (0x30D1, 2) (the
    subindex decimal unless it starts with 0x)."""
    m = _OBJECT.match(text.strip())
    sub = m.group(2) if m is not None else None
    value = 0 if sub is None else int(sub, 16) if sub.startswith("0x") else int(sub, 10)
    if m is None or value > 255:
        raise ConfigError(f'{where} must be an object as "0xINDEX" or "0xINDEX:SUB" (e.g. "0x30D1:2"), not "{text}"')
    return int(m.group(1), 16), value


@dataclass(frozen=True)
class Cia402Config:
    """``[drive.cia402]``: a CiA 402 drive over CANopen (design/drives.md)."""

    eds: str = param("", "the drive's EDS or DCF, relative to the rig file (design/drives.md)")
    node_id: int = param(1, "CiA 301: the drive's node id, 1-127", unit="1", ge=1, le=127)
    host_node_id: int = param(127, "CiA 301: the node id the host's own heartbeat comes from", unit="1", ge=1, le=127)
    mode: Literal["csv", "pv"] = param(
        "csv", "CiA 402 6060h: csv = cyclic synchronous velocity (9), pv = profile velocity (3)"
    )
    velocity_per_rad_s: float = param(
        60.0 / (2 * 3.141592653589793),
        "drive velocity units per rad/s at the motor shaft (EPOS4: rpm, 9.5493)",
        unit="1/(rad/s)",
        gt=0,
        le=1e9,
    )
    position_per_rad: float = param(
        651.9, "drive position units per rad (encoder increments: 4096 / 2 pi = 651.9)", unit="1/rad", gt=0, le=1e12
    )
    current_object: str = param(
        "0x6078", "CiA 402 6078h current actual (per mille of rated current, int16) or a vendor object (0x30D1:2)"
    )
    current_per_a: float = param(
        1000.0, "current object units per A (6078h: 1000 / rated current in A; EPOS4 30D1h:02 mA: 1000)", gt=0, le=1e9
    )
    heartbeat_s: float = param(
        0.010, "CiA 301 1017h: the drive's and the host's heartbeat period (whole ms)", unit="s", ge=0.001, le=1.0
    )
    heartbeat_timeout_s: float = param(
        0.0,
        "CiA 301 1016h: a heartbeat missing this long is lost (whole ms); 0 = 2 x heartbeat_s (design/drives.md)",
        unit="s",
        ge=0.0,
        le=10.0,
    )
    sdo_timeout_s: float = param(0.3, "CiA 301: the SDO answer time allowed at set-up", unit="s", gt=0, le=5.0)

    def __post_init__(self) -> None:
        if not self.eds:
            raise ConfigError('drive.cia402.eds is missing: name the drive\'s EDS or DCF file (e.g. "epos4.eds")')
        if self.host_node_id == self.node_id:
            raise ConfigError(f"drive.cia402.host_node_id must differ from node_id ({self.node_id})")
        parse_object(self.current_object, "drive.cia402.current_object")
        for name in ("heartbeat_s", "heartbeat_timeout_s"):
            ms = getattr(self, name) * 1e3
            if abs(ms - round(ms)) > 1e-6:
                raise ConfigError(f"drive.cia402.{name} must be whole milliseconds (CiA 301), not {ms:g} ms")
        if self.heartbeat_timeout_s and self.heartbeat_timeout_s <= self.heartbeat_s:
            raise ConfigError(
                f"drive.cia402.heartbeat_timeout_s ({self.heartbeat_timeout_s:g} s) must be longer than "
                f"heartbeat_s ({self.heartbeat_s:g} s)"
            )

    @property
    def consumer_timeout_s(self) -> float:
        """The heartbeat time after which a heartbeat is lost (both ways)."""
        return self.heartbeat_timeout_s or 2.0 * self.heartbeat_s

    @property
    def mode_code(self) -> int:
        return 9 if self.mode == "csv" else 3


@dataclass(frozen=True)
class OdriveConfig:
    """``[drive.odrive]``: an ODrive on CAN Simple (design/drives.md)."""

    node_id: int = param(0, "ODrive CAN Simple: the axis' node_id, 0-63 (identifier = node_id << 5 | cmd)", ge=0, le=63)
    dbc: str = param(
        "",
        "the CAN Simple DBC file, relative to the rig file; empty: the one shipped (exo_cli/rig/odrive_cansimple.dbc)",
    )
    heartbeat_timeout_s: float = param(
        0.010,
        "no Heartbeat for this long: safety stop (the ODrive sends it at axis.config.can.heartbeat_msg_rate_ms; "
        "a cyclic rate above the drive timeout is refused at start-up)",
        unit="s",
        gt=0,
        le=1.0,
    )
    request_each_tick: bool = param(
        False,
        "false: Get_Encoder_Estimates and Get_Iq are cyclic (encoder_msg_rate_ms, iq_msg_rate_ms on the ODrive); "
        "true: requested by remote frames each tick",
    )

    def __post_init__(self) -> None:
        pass


def check_files(cia: Cia402Config | None, odrive: OdriveConfig | None, folder: Path, source: str) -> None:
    """The EDS/DCF and the DBC the drive table names exist (paths relative to the rig file)."""
    if cia is not None:
        p = resolve(cia.eds, folder)
        if not p.is_file():
            raise ConfigError(f"{source}: drive.cia402.eds: the EDS file {p} does not exist.")
    if odrive is not None and odrive.dbc:
        p = resolve(odrive.dbc, folder)
        if not p.is_file():
            raise ConfigError(f"{source}: drive.odrive.dbc: the DBC file {p} does not exist.")


def resolve(path: str, folder: Path) -> Path:
    p = Path(path).expanduser()
    return p if p.is_absolute() else folder / p
