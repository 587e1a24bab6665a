"""Layout of the ``exo-trial/1`` HDF5 trial file (contract: ``design/trial-format.md``).

One table of datasets, shared by the writer and the reader, so that both agree on names, dtypes
and units. More datasets may be added; none of these may be renamed, dropped or change meaning
without a new schema version.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SCHEMA = "exo-trial/1"
SCHEMA_NAME, SCHEMA_VERSION = SCHEMA.split("/")


@dataclass(frozen=True)
class Channel:
    """One 1-D dataset of ``/signals`` or ``/truth``: one sample per control tick."""

    name: str
    dtype: type
    unit: str
    description: str


SIGNALS: tuple[Channel, ...] = (
    Channel("time", np.float64, "s", "time since the trial started, at the start of the tick"),
    Channel("trunk_angle", np.float64, "rad", "measured trunk flexion angle theta_a (IMU)"),
    Channel("trunk_velocity", np.float64, "rad/s", "measured d(theta_a)/dt (IMU gyro)"),
    Channel("trunk_acceleration", np.float64, "rad/s^2", "measured d2(theta_a)/dt2 (IMU)"),
    Channel("force_ref", np.float64, "N", "assistive force reference F_r (virtual impedance)"),
    Channel("force", np.float64, "N", "measured cable force at the exoskeleton end (load cell)"),
    Channel("motor_current", np.float64, "A", "measured motor current"),
    Channel("motor_velocity", np.float64, "rad/s", "measured motor shaft velocity"),
    Channel("velocity_ref", np.float64, "rad/s", "motor velocity reference sent (closed loop)"),
    Channel("current_ref", np.float64, "A", "motor current reference sent (open loop; else 0)"),
    Channel("cycle", np.int32, "1", "stoop cycle index from 0; -1 outside the cycles"),
    Channel("phase", np.int8, "1", "0 flexion, 1 extension, -1 outside a cycle"),
    Channel("drive_mode", np.int8, "1", "drive mode sent: 0 disabled, 1 velocity, 2 current; -1 unknown"),
    Channel(
        "motor_position",
        np.float64,
        "rad",
        "measured motor shaft position (rig: DriveSensors.position; positive winds cable in)",
    ),
)

TRUTH: tuple[Channel, ...] = (
    Channel("trunk_angle", np.float64, "rad", "true trunk angle, before IMU noise and latency"),
    Channel("tension_exo", np.float64, "N", "true cable tension at the exoskeleton end"),
    Channel("tension_motor", np.float64, "N", "true cable tension at the motor end of the sheath"),
    Channel("cable_position_motor", np.float64, "m", "cable reeled in at the pulley, x_m"),
    Channel("cable_position_exo", np.float64, "m", "cable reeled in at the exoskeleton end, x_e"),
    Channel("friction_state", np.float64, "1", "sheath friction state z in [-1, 1]"),
    Channel("motor_torque", np.float64, "N m", "electromagnetic motor torque K_t i"),
)

TIMING: tuple[Channel, ...] = (
    Channel("period", np.float64, "s", "time between this tick's start and the previous one's"),
    Channel("compute", np.float64, "s", "time spent in the tick"),
    Channel("lateness", np.float64, "s", "start of the tick minus its absolute deadline"),
)

ROOT_ATTRS: tuple[str, ...] = (
    "schema",
    "software_version",
    "created_utc",
    "plant",
    "subject",
    "load_kg",
    "control_mode",
    "rate_hz",
    "protocol_toml",
    "config_json",
    "seed",
    "status",
    "abort_reason",
)

STATUS_RUNNING = "running"
STATUS_COMPLETE = "complete"
STATUS_ABORTED = "aborted"
STATUSES = (STATUS_RUNNING, STATUS_COMPLETE, STATUS_ABORTED)

EVENT_DTYPE = np.dtype(
    [
        ("time", np.float64),
        ("tick", np.int64),
        ("kind", "S24"),
        ("message", "S200"),
    ]
)

SIGNAL_NAMES = tuple(c.name for c in SIGNALS)
#: what every reader can rely on; ``drive_mode`` and ``motor_position`` (trial-format.md: files
#: written before it was added lack it) are optional for readers
REQUIRED_SIGNALS = SIGNAL_NAMES[:12]
#: written by every trial since it was added; absent from older files
OPTIONAL_SIGNALS = ("drive_mode", "motor_position")
TRUTH_NAMES = tuple(c.name for c in TRUTH)
