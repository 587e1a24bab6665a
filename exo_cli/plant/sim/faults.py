"""Faults injected into the simulated plant: the same switches as the rig emulator's.

Each fault starts at a time (s since the trial started) on one plant of the batch or on all, and
lasts to the end. Sensor faults change what the plant reports; physical faults change the plant
itself. The plant-independent supervisor must answer each with a safety stop (``tests/run``).
"""

from __future__ import annotations

from dataclasses import dataclass

from exo_cli.errors import ConfigError

FAULT_KINDS: dict[str, str] = {
    "drive-dropout": "the drive stops sending DriveStatus and DriveSensors",
    "imu-dropout": "the IMU stops sending frames",
    "imu-freeze": "the IMU repeats its last frame (no new valid frame arrives)",
    "imu-noise": "the IMU angle gets VALUE rad RMS of extra noise",
    "imu-nan": "the IMU angle is not a number",
    "force-nan": "the load-cell force is not a number",
    "force-spike": "the load cell reads VALUE N more",
    "load-cell-drift": "the load-cell zero drifts by VALUE N/s",
    "load-cell-saturation": "the load cell reads its full scale",
    "cable-slack": "the cable slips VALUE m at its anchor",
    "cable-break": "the cable breaks",
    "drive-fault": "the drive raises its fault flag and disables itself",
    "drive-ignores": "the drive keeps answering but stops applying commands",
}

DEFAULT_VALUES = {"imu-noise": 0.2, "force-spike": 400.0, "load-cell-drift": -150.0, "cable-slack": 0.08}


@dataclass(frozen=True)
class SimFault:
    kind: str
    at_s: float
    value: float = 0.0
    #: plant of the batch it hits; None: every plant
    element: int | None = None

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ConfigError(f"unknown fault {self.kind!r} (known: {', '.join(FAULT_KINDS)})")
        if not self.at_s >= 0:
            raise ConfigError(f"fault {self.kind!r}: its time must be >= 0 s")


def parse_fault(text: str) -> SimFault:
    """``KIND@TIME[:VALUE]``, e.g. ``imu-dropout@12.5`` or ``force-spike@20:350``."""
    kind, sep, rest = text.partition("@")
    if not sep:
        raise ConfigError(f"--fault {text!r}: write KIND@TIME[:VALUE], e.g. imu-dropout@12.5")
    at, _, value = rest.partition(":")
    try:
        at_s = float(at)
        val = float(value) if value else DEFAULT_VALUES.get(kind, 0.0)
    except ValueError:
        raise ConfigError(f"--fault {text!r}: TIME and VALUE must be numbers") from None
    return SimFault(kind=kind, at_s=at_s, value=val)
