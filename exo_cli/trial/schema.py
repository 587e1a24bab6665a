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
    #: lossy storage step in ``unit``: the writer rounds the samples to multiples of it (a power
    #: of two, so the rounded float64 has only a few significant bits and shuffle + deflate
    #: compress it). At least 10x finer than the channel's measurement resolution
    #: (trial-format.md "Storage"), stated in the dataset's ``precision`` attribute; the error
    #: is at most half of it; NaN and infinities are kept. None: stored exactly
    precision: float | None = None


SIGNALS: tuple[Channel, ...] = (
    Channel("time", np.float64, "s", "time since the trial started, at the start of the tick"),
    Channel("trunk_angle", np.float64, "rad", "measured trunk flexion angle theta_a (IMU)", 2.0**-17),
    Channel("trunk_velocity", np.float64, "rad/s", "measured d(theta_a)/dt (IMU gyro)", 2.0**-17),
    Channel("trunk_acceleration", np.float64, "rad/s^2", "measured d2(theta_a)/dt2 (IMU)", 2.0**-10),
    Channel("force_ref", np.float64, "N", "assistive force reference F_r (virtual impedance)", 2.0**-10),
    Channel("force", np.float64, "N", "measured cable force at the exoskeleton end (load cell)", 2.0**-10),
    Channel("motor_current", np.float64, "A", "measured motor current", 2.0**-14),
    Channel("motor_velocity", np.float64, "rad/s", "measured motor shaft velocity", 2.0**-14),
    Channel("velocity_ref", np.float64, "rad/s", "motor velocity reference sent (closed loop)", 2.0**-14),
    Channel("current_ref", np.float64, "A", "motor current reference sent (open loop; else 0)", 2.0**-14),
    Channel("cycle", np.int32, "1", "stoop cycle index from 0; -1 outside the cycles"),
    Channel("phase", np.int8, "1", "0 flexion, 1 extension, -1 outside a cycle"),
    Channel("drive_mode", np.int8, "1", "drive mode sent: 0 disabled, 1 velocity, 2 current; -1 unknown"),
    Channel(
        "motor_position",
        np.float64,
        "rad",
        "measured motor shaft position (rig: DriveSensors.position; positive winds cable in)",
        2.0**-17,
    ),
    Channel(
        "force_ref_law",
        np.float64,
        "N",
        "F_r of the virtual impedance law (eq. 14; a bench reference: the prescribed one), clamped to "
        "[0, limit] and ramped in, before the minimum tension; 0 while the drive is held disabled",
        2.0**-10,
    ),
)

# Precisions: powers of two, each at least 10x finer than what the channel is measured with
# (trial-format.md "Storage"; sources: design/rig-interface.md's CAN scalings, plant.md's sensor
# figures): force, force_ref 2^-10 = 0.00098 N (the drive's cable_force: 0.01 N per bit; the
# simulated 16-bit ADC over +-890 N: 0.027 N); motor_current, current_ref 2^-14 = 6.1e-5 A (1 mA
# per bit); motor_velocity, velocity_ref 6.1e-5 rad/s (0.001 rad/s per bit); motor_position
# 2^-17 = 7.6e-6 rad (0.0001 rad per bit); trunk_angle, trunk_velocity 7.6e-6 (IMU noise >= 0.05
# deg = 8.7e-4 rad RMS, gyro >= 1.4e-3 rad/s RMS at 500 Hz); trunk_acceleration 0.00098 rad/s^2
# (noise 0.035 rad/s^2 RMS). /truth has no sensor: the step of the matching sensor channel, or
# 2^-27 = 7.5e-9 m for the cable (0.0001 rad of the motor through the 36:1 gearbox at the 50 mm
# pulley: 1.4e-7 m), 2^-20 = 9.5e-7 for the friction state in [-1, 1] and for the motor torque
# in N m (1 mA times K_t = 0.29 N m/A: 2.9e-4 N m). ``time``, the integer channels and /timing
# are stored exactly.

TRUTH: tuple[Channel, ...] = (
    Channel("trunk_angle", np.float64, "rad", "true trunk angle, before IMU noise and latency", 2.0**-17),
    Channel("tension_exo", np.float64, "N", "true cable tension at the exoskeleton end", 2.0**-10),
    Channel("tension_motor", np.float64, "N", "true cable tension at the motor end of the sheath", 2.0**-10),
    Channel("cable_position_motor", np.float64, "m", "cable reeled in at the pulley, x_m", 2.0**-27),
    Channel("cable_position_exo", np.float64, "m", "cable reeled in at the exoskeleton end, x_e", 2.0**-27),
    Channel("friction_state", np.float64, "1", "sheath friction state z in [-1, 1]", 2.0**-20),
    Channel("motor_torque", np.float64, "N m", "electromagnetic motor torque K_t i", 2.0**-20),
)

TIMING: tuple[Channel, ...] = (
    Channel("period", np.float64, "s", "time between this tick's start and the previous one's"),
    Channel("compute", np.float64, "s", "time spent in the tick"),
    Channel("lateness", np.float64, "s", "start of the tick minus its absolute deadline"),
    Channel(
        "prefetch",
        np.float64,
        "s",
        "time the plant spent receiving its inputs before the deadline (in the clock's spin, not in compute)",
    ),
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
OPTIONAL_SIGNALS = ("drive_mode", "motor_position", "force_ref_law")
TRUTH_NAMES = tuple(c.name for c in TRUTH)
