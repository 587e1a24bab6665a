"""The one small interface between the controller/runner and any plant.

A plant gives the latest sensor sample, takes a drive command, and stops safely. The runner
never knows whether it drives the simulated plant or the rig. Samples and commands are rows of
preallocated float64 arrays with a batch dimension (``(batch, N_SENSORS)``,
``(batch, N_COMMANDS)``), so that the same compiled controller steps one rig or a thousand
simulated plants; the column indices below are the contract.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from exo_cli.protocol.schema import SafetyConfig

# --- sensor sample columns -------------------------------------------------------------------
S_TIME = 0  #: s, time of the sample (plant clock, since the trial started)
S_TRUNK_ANGLE = 1  #: rad, IMU pitch (0 upright, + forward)
S_TRUNK_VELOCITY = 2  #: rad/s
S_TRUNK_ACCELERATION = 3  #: rad/s^2
S_FORCE = 4  #: N, load cell at the exoskeleton end
S_MOTOR_CURRENT = 5  #: A
S_MOTOR_VELOCITY = 6  #: rad/s, motor shaft
S_MOTOR_POSITION = 7  #: rad, motor shaft since power-up
S_IMU_AGE = 8  #: s since the last valid IMU frame arrived
S_DRIVE_AGE = 9  #: s since the last DriveStatus arrived
S_DRIVE_FLAGS = 10  #: DriveStatus flags (bit 0 enabled, 1 fault, 2 over-current, 3 over-temp, 4 watchdog)
S_COUNTER_LAG = 11  #: commands sent minus the drive's counter_echo (mod 256)
N_SENSORS = 12

# --- drive command columns -------------------------------------------------------------------
C_MODE = 0  #: 0 disabled, 1 velocity control, 2 current control (design/rig-interface.md)
C_VELOCITY_REF = 1  #: rad/s, motor shaft
C_CURRENT_REF = 2  #: A
N_COMMANDS = 3

MODE_DISABLED = 0
MODE_VELOCITY = 1
MODE_CURRENT = 2

FLAG_ENABLED = 1
FLAG_FAULT = 2
FLAG_OVERCURRENT = 4
FLAG_OVERTEMP = 8
FLAG_WATCHDOG = 16


def new_sensors(batch: int) -> np.ndarray:
    return np.zeros((batch, N_SENSORS))


def new_commands(batch: int) -> np.ndarray:
    return np.zeros((batch, N_COMMANDS))


class Plant(ABC):
    """What the runner needs of a plant: sense, command, advance, stop safely."""

    #: ``sim`` or ``rig`` (the trial file's ``plant`` attribute)
    kind: str
    #: number of plants stepped together
    batch: int
    #: nominal control rate
    rate_hz: float

    def start(self) -> None:  # noqa: B027 - a plant without start-up checks
        """Start-up checks before the trial (the rig: drive answers, IMU streams, re-arm)."""

    def prefetch(self) -> None:  # noqa: B027 - a plant whose inputs need no receiving
        """Receive what has arrived, before the tick's deadline: the real-time clock calls it as
        it wakes, in the slack before its spin (``exo_cli.run.clock``), so that :meth:`read` finds
        the inputs decoded (the rig: its CAN drain and IMU poll). Never blocks."""

    @abstractmethod
    def read(self, sensors: np.ndarray) -> None:
        """Write the latest sensor sample of every plant of the batch into ``sensors``."""

    @abstractmethod
    def command(self, commands: np.ndarray) -> None:
        """Send one drive command per plant (mode, velocity reference, current reference)."""

    def advance(self) -> None:  # noqa: B027 - time passes by itself on the rig
        """Let one control period pass: the simulated plant integrates its physics; on the rig
        time passes by itself and this does nothing."""

    @abstractmethod
    def safe_stop(self, b: int | None = None) -> None:
        """Disable the drive of plant ``b`` (all plants when None) now: mode 0 at once, without
        waiting for the next tick. Callable from any state, more than once."""

    def stop_detail(self, b: int = 0) -> str:
        """The plant's own words for what the supervisor stopped plant ``b`` for (the rig: the
        drive protocol's decoded fault, design/drives.md), appended to the stop's reason; ''."""
        return ""

    def file_attrs(self) -> dict[str, Any]:
        """More root attributes of the trial file (the rig: ``drive_protocol``, ``drive_identity``)."""
        return {}

    def read_truth(self, truth: np.ndarray) -> bool:
        """Write the plant's true state into ``truth`` (simulated plant only); False if none."""
        return False

    def describe(self) -> dict[str, Any]:
        """Plant parameters for the trial file's ``config_json``."""
        return {}

    def safety_limits(self, safety: SafetyConfig) -> SafetyConfig:
        """The limits the supervisor and controller enforce on this plant: the protocol's
        ``safety``, made stricter by the plant's own (the rig file's ``[limits]``), never looser."""
        return safety

    def close(self) -> None:  # noqa: B027 - nothing to release by default
        """Release the plant's resources (the rig: the bus, the serial port)."""
