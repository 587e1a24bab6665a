"""Safety supervisor: decides, every tick and for every plant of the batch, whether to stop.

Checks (``design/rig-interface.md``, "Timeouts the host enforces", and ``design/peers.md``): no
DriveStatus for ``drive_timeout_s``; no valid IMU frame for ``imu_timeout_s``; measured cable
force above the hard limit; any non-finite sensor value; trunk angle out of range; the drive's
fault, over-current, over-temperature and watchdog flags; a ``counter_echo`` lagging the sent
counter; a drive that answers but does not follow its velocity commands. A stop is final for
the trial: the runner then sends mode 0 for at least ``stop_hold_s`` and closes the file as
``aborted`` with the reason.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba as nb
import numpy as np

from exo_cli.plant.base import (
    C_MODE,
    C_VELOCITY_REF,
    FLAG_ENABLED,
    FLAG_FAULT,
    FLAG_OVERCURRENT,
    FLAG_OVERTEMP,
    FLAG_WATCHDOG,
    N_SENSORS,
    S_COUNTER_LAG,
    S_DRIVE_AGE,
    S_DRIVE_FLAGS,
    S_FORCE,
    S_IMU_AGE,
    S_MOTOR_CURRENT,
    S_MOTOR_POSITION,
    S_MOTOR_VELOCITY,
    S_TIME,
    S_TRUNK_ANGLE,
    S_TRUNK_VELOCITY,
)
from exo_cli.protocol.schema import SafetyConfig, TransmissionConfig

# reason codes (0: all well)
OK = 0
FORCE_LIMIT = 1
NON_FINITE = 2
ANGLE_RANGE = 3
IMU_TIMEOUT = 4
DRIVE_TIMEOUT = 5
DRIVE_FAULT = 6
WATCHDOG = 7
COUNTER_LAG = 8
NOT_FOLLOWING = 9
WRITER_FAILED = 10
INTERRUPT = 11
DRIVE_DISABLED = 12
IMU_IMPLAUSIBLE = 13
LOAD_CELL_DISAGREES = 14
CABLE_TAKEUP = 15
FORCE_JUMP = 16
TARE_NOT_STILL = 17
TARE_NOT_UPRIGHT = 18

KINDS = {
    FORCE_LIMIT: "safety-stop",
    NON_FINITE: "safety-stop",
    ANGLE_RANGE: "safety-stop",
    IMU_TIMEOUT: "dropout",
    DRIVE_TIMEOUT: "dropout",
    DRIVE_FAULT: "drive-fault",
    WATCHDOG: "drive-fault",
    COUNTER_LAG: "drive-fault",
    NOT_FOLLOWING: "drive-fault",
    WRITER_FAILED: "write-failure",
    INTERRUPT: "interrupt",
    DRIVE_DISABLED: "drive-fault",
    IMU_IMPLAUSIBLE: "sensor-fault",
    LOAD_CELL_DISAGREES: "sensor-fault",
    CABLE_TAKEUP: "safety-stop",
    FORCE_JUMP: "safety-stop",
    TARE_NOT_STILL: "safety-stop",
    TARE_NOT_UPRIGHT: "safety-stop",
}

# limit columns
# fmt: off
(L_MAX_FORCE, L_ANGLE_MIN, L_ANGLE_MAX, L_IMU_TIMEOUT, L_DRIVE_TIMEOUT, L_COUNTER_LAG,
 L_FOLLOW_ERR, L_FOLLOW_TIME, L_DT, L_MAX_RATE, L_MAX_STEP, L_CHECK_MIN_N, L_RATIO_MIN,
 L_RATIO_MAX, L_CHECK_TIME, L_SLACK_N, L_MAX_TAKEUP, L_N_PER_A, L_M_PER_RAD, L_MAX_DF,
 L_TAUT_N, L_FRICTION_N, L_VISCOUS_N_S_PER_RAD, L_FRICTION_SPEED, L_GAIN_MAX, L_GAIN_MIN,
 N_LIMITS) = range(27)
# fmt: on
# state columns: how long conditions have lasted, what was sent last, the previous angle
# fmt: off
(V_FOLLOW_S, V_LAST_MODE, V_LAST_VREF, V_DISABLED_S, V_PREV_ANGLE, V_HAS_PREV, V_RATIO_S,
 V_SLACK, V_SLACK_POS, V_PREV_FORCE, V_PREV_TIME, N_VSTATE) = range(12)
# fmt: on


@nb.njit(cache=True)
def check(lim: np.ndarray, v: np.ndarray, sensors: np.ndarray, detail: np.ndarray, codes: np.ndarray) -> int:
    """Write a reason code per plant into ``codes`` (0: fine) and the offending value into
    ``detail``; return how many plants must stop."""
    n_bad = 0
    for b in range(lim.shape[0]):
        code, val = check_one(lim[b], v[b], sensors[b])
        codes[b] = code
        detail[b] = val
        if code != OK:
            n_bad += 1
    return n_bad


@nb.njit(cache=True)
def check_one(lim: np.ndarray, v: np.ndarray, sensors: np.ndarray) -> tuple[int, float]:
    """:func:`check` of one plant (its rows): (reason code, the offending value)."""
    code = OK
    val = 0.0
    for c in range(N_SENSORS):
        if not math.isfinite(sensors[c]):
            code = NON_FINITE
            val = float(c)
            break
    if code == OK:
        flags = int(sensors[S_DRIVE_FLAGS])
        force = sensors[S_FORCE]
        angle = sensors[S_TRUNK_ANGLE]
        # the rate checks allow for the real time since the previous sample: after a stall
        # of the host, one tick sees the change of several
        ticks = max((sensors[S_TIME] - v[V_PREV_TIME]) / lim[L_DT], 1.0) if v[V_HAS_PREV] > 0.0 else 1.0
        if sensors[S_DRIVE_AGE] > lim[L_DRIVE_TIMEOUT]:
            code = DRIVE_TIMEOUT
            val = sensors[S_DRIVE_AGE]
        elif sensors[S_IMU_AGE] > lim[L_IMU_TIMEOUT]:
            code = IMU_TIMEOUT
            val = sensors[S_IMU_AGE]
        elif force > lim[L_MAX_FORCE]:
            code = FORCE_LIMIT
            val = force
        elif flags & FLAG_WATCHDOG:
            code = WATCHDOG
            val = float(flags)
        elif flags & (FLAG_FAULT | FLAG_OVERCURRENT | FLAG_OVERTEMP):
            code = DRIVE_FAULT
            val = float(flags)
        elif angle < lim[L_ANGLE_MIN] or angle > lim[L_ANGLE_MAX]:
            code = ANGLE_RANGE
            val = angle
        elif sensors[S_COUNTER_LAG] > lim[L_COUNTER_LAG]:
            code = COUNTER_LAG
            val = sensors[S_COUNTER_LAG]
        elif v[V_HAS_PREV] > 0.0 and abs(force - v[V_PREV_FORCE]) > lim[L_MAX_DF] * ticks:
            code = FORCE_JUMP
            val = force - v[V_PREV_FORCE]
        elif abs(sensors[S_TRUNK_VELOCITY]) > lim[L_MAX_RATE]:
            code = IMU_IMPLAUSIBLE
            val = sensors[S_TRUNK_VELOCITY]
        elif v[V_HAS_PREV] > 0.0 and abs(angle - v[V_PREV_ANGLE]) > lim[L_MAX_STEP] * ticks:
            code = IMU_IMPLAUSIBLE
            val = angle - v[V_PREV_ANGLE]
        elif v[V_DISABLED_S] > lim[L_DRIVE_TIMEOUT]:
            # commanded on, reporting off for longer than a drive timeout
            code = DRIVE_DISABLED
            val = float(flags)
        else:
            # a drive that answers but does not follow: in velocity mode, the measured
            # velocity stays far from the reference for follow_time
            if v[V_LAST_MODE] == 1.0:
                err = abs(v[V_LAST_VREF] - sensors[S_MOTOR_VELOCITY])
                if err > lim[L_FOLLOW_ERR]:
                    v[V_FOLLOW_S] += lim[L_DT]
                else:
                    v[V_FOLLOW_S] = 0.0
                if v[V_FOLLOW_S] > lim[L_FOLLOW_TIME]:
                    code = NOT_FOLLOWING
                    val = err
            else:
                v[V_FOLLOW_S] = 0.0
            # analytic redundancy: the load cell against the force the motor current implies
            # through the nameplate transmission. design/plant.md's chain: k_t I = (r / N) T_e
            # exp(mu Theta z) / eta_d + tau_c sign(w) + b w + J dw/dt reeling in (x eta_b for
            # 1 / eta_d paying out), so the signed implied force lies within [g_min F - f,
            # g_max F + f]: g the capstan and gear gains (force_current_gain_*), f the motor
            # friction as cable force, up to 36 + 10 N at any force. The bare ratio (within
            # ratio_min-ratio_max of |implied|) is sound where f is small against the force;
            # where it is not, it misreads friction as a fault (a plant with 0.05 N m of
            # Coulomb friction reeling in at 6 N: ratio 0.13; one paying out at 210 N: 4.2).
            # So a reading is out only if the friction band cannot explain it either; the bare
            # ratio alone decides nothing more than before. Inertia: force_check_time_s.
            current_n = sensors[S_MOTOR_CURRENT] * lim[L_N_PER_A]
            implied = abs(current_n)
            speed = min(abs(sensors[S_MOTOR_VELOCITY]), lim[L_FRICTION_SPEED])
            friction = lim[L_FRICTION_N] + lim[L_VISCOUS_N_S_PER_RAD] * speed
            if v[V_LAST_MODE] != 0.0 and implied > lim[L_CHECK_MIN_N]:
                reads_low = force < lim[L_RATIO_MIN] * implied and force * lim[L_GAIN_MAX] < implied - friction
                reads_high = force > lim[L_RATIO_MAX] * implied and current_n < force * lim[L_GAIN_MIN] - friction
                if reads_low or reads_high:
                    v[V_RATIO_S] += lim[L_DT]
                else:
                    v[V_RATIO_S] = 0.0
            else:
                v[V_RATIO_S] = 0.0
            # a broken or unhooked cable: the motor reels in and no force comes. Slack from
            # below L_SLACK_N until the force rises above L_TAUT_N (hysteresis: with a
            # load-cell offset near L_SLACK_N a broken cable's reading hovers about it, and
            # each crossing must not restart the count)
            pos = sensors[S_MOTOR_POSITION]
            if force < lim[L_SLACK_N]:
                if v[V_SLACK] == 0.0:
                    v[V_SLACK] = 1.0
                    v[V_SLACK_POS] = pos
            elif force > lim[L_TAUT_N]:
                v[V_SLACK] = 0.0
            if v[V_SLACK] != 0.0:
                v[V_SLACK_POS] = min(v[V_SLACK_POS], pos)
                takeup = (pos - v[V_SLACK_POS]) * lim[L_M_PER_RAD]
            else:
                takeup = 0.0
            if code == OK and v[V_RATIO_S] > lim[L_CHECK_TIME]:
                code = LOAD_CELL_DISAGREES
                val = force / implied if implied > 0 else 0.0
            elif code == OK and takeup > lim[L_MAX_TAKEUP]:
                code = CABLE_TAKEUP
                val = takeup
    if code != NON_FINITE:
        v[V_PREV_ANGLE] = sensors[S_TRUNK_ANGLE]
        v[V_PREV_FORCE] = sensors[S_FORCE]
        v[V_PREV_TIME] = sensors[S_TIME]
        v[V_HAS_PREV] = 1.0
    if code != NON_FINITE and v[V_LAST_MODE] != 0.0 and not (int(sensors[S_DRIVE_FLAGS]) & FLAG_ENABLED):
        v[V_DISABLED_S] += lim[L_DT]
    else:
        v[V_DISABLED_S] = 0.0
    return code, val


@nb.njit(cache=True)
def note_commands(v: np.ndarray, commands: np.ndarray) -> None:
    """Remember what was sent (the next check compares the drive's answer with it)."""
    for b in range(v.shape[0]):
        note_command_one(v[b], commands[b])


@nb.njit(cache=True)
def note_command_one(v: np.ndarray, commands: np.ndarray) -> None:
    """:func:`note_commands` of one plant."""
    v[V_LAST_MODE] = commands[C_MODE]
    v[V_LAST_VREF] = commands[C_VELOCITY_REF]


SENSOR_NAMES = (
    "time",
    "trunk angle",
    "trunk velocity",
    "trunk acceleration",
    "cable force",
    "motor current",
    "motor velocity",
    "motor position",
    "IMU age",
    "drive age",
    "drive flags",
    "counter lag",
)


def describe(code: int, value: float) -> str:
    """One sentence for an operator."""
    if code == FORCE_LIMIT:
        return f"cable force {value:.1f} N above the hard limit"
    if code == NON_FINITE:
        return f"non-finite {SENSOR_NAMES[int(value)]} reading"
    if code == ANGLE_RANGE:
        return f"trunk angle {math.degrees(value):.1f} deg out of the allowed range"
    if code == IMU_TIMEOUT:
        return f"no valid IMU frame for {value * 1e3:.1f} ms"
    if code == DRIVE_TIMEOUT:
        return f"no DriveStatus for {value * 1e3:.1f} ms (or no DriveSensors or load-cell sample, whichever is older)"
    if code == DRIVE_FAULT:
        return f"drive fault flags 0x{int(value):02x}"
    if code == WATCHDOG:
        return "drive command watchdog tripped"
    if code == COUNTER_LAG:
        return f"drive counter_echo lags by {int(value)} frames: commands are being lost"
    if code == NOT_FOLLOWING:
        return f"drive does not follow its velocity commands (error {value:.1f} rad/s)"
    if code == DRIVE_DISABLED:
        return f"drive reports disabled while commanded (flags 0x{int(value):02x})"
    if code == IMU_IMPLAUSIBLE:
        return f"implausible IMU reading ({value:.3g} rad or rad/s): sensor fault"
    if code == LOAD_CELL_DISAGREES:
        return (
            f"load cell and motor current disagree (measured / current-implied force {value:.2f}): "
            "load-cell fault or broken cable"
        )
    if code == FORCE_JUMP:
        return f"cable force changed by {value:.0f} N in one tick: cable slipped or broke, or load-cell fault"
    if code == CABLE_TAKEUP:
        return f"motor reeled in {value * 1e3:.0f} mm of cable without force: broken or unhooked cable"
    if code == TARE_NOT_STILL:
        return (
            f"the trunk moved {math.degrees(value):.1f} deg during the upright tare: its zero would be wrong; "
            "the drive was not enabled (stand upright and still, then start again)"
        )
    if code == TARE_NOT_UPRIGHT:
        return (
            f"the IMU read {math.degrees(value):.1f} deg during the upright tare: the subject was not upright "
            "(or the IMU is mounted wrong); the drive was not enabled"
        )
    if code == WRITER_FAILED:
        return "the trial file could not be written"
    if code == INTERRUPT:
        return "stopped by the user"
    return f"unknown reason {code}"


class Supervisor:
    """Batch safety supervisor; allocation-free per tick."""

    def __init__(
        self,
        safety: Sequence[SafetyConfig],
        rate_hz: float,
        transmission: Sequence[TransmissionConfig] | None = None,
    ) -> None:
        self.batch = len(safety)
        self.lim = np.zeros((self.batch, N_LIMITS))
        trans = transmission or [TransmissionConfig()] * self.batch
        for b, (s, tr) in enumerate(zip(safety, trans, strict=True)):
            self.lim[b] = self.limits_row(s, rate_hz, tr)
        self.v = np.zeros((self.batch, N_VSTATE))
        self.codes = np.zeros(self.batch, dtype=np.int64)
        self.detail = np.zeros(self.batch)
        self.tare_max_motion_rad = np.array([s.tare_max_motion_rad for s in safety])
        self.tare_max_angle_rad = np.array([s.tare_max_angle_rad for s in safety])

    def rezeroed(self, force_change_n: np.ndarray, angle_change_rad: np.ndarray) -> None:
        """The tare (or a re-zero) moved the zero of the force by ``force_change_n`` and of the
        angle by ``angle_change_rad`` (what it subtracts from every later reading, per plant):
        the previous sample the rate checks compare with (FORCE_JUMP, the IMU's angle step) is
        moved by the same, so the next check compares two readings on one zero. Without it the
        first tick after the upright tare saw the whole zero as a step in one tick: an amplifier
        zero above ``max_force_rate_n_s`` / rate (15 N at the defaults), or an IMU mounted more
        than ``max_angle_step_rad`` (0.1 rad) off, stopped every trial as the drive was enabled."""
        self.v[:, V_PREV_FORCE] -= force_change_n
        self.v[:, V_PREV_ANGLE] -= angle_change_rad

    def check_tare(self, angle_mean_rad: np.ndarray, angle_range_rad: np.ndarray) -> int:
        """At the end of the upright tare, before the drive is enabled: a trunk that moved
        during it, or was not upright, would give a wrong zero of the assistance law (F = K
        sin(theta)). Sets ``codes`` and ``detail`` like :meth:`check`; returns how many failed."""
        self.codes[:] = OK
        moved = angle_range_rad > self.tare_max_motion_rad
        bent = np.abs(angle_mean_rad) > self.tare_max_angle_rad
        self.codes[bent] = TARE_NOT_UPRIGHT
        self.detail[bent] = angle_mean_rad[bent]
        self.codes[moved] = TARE_NOT_STILL
        self.detail[moved] = angle_range_rad[moved]
        return int(np.count_nonzero(moved | bent))

    @staticmethod
    def limits_row(s: SafetyConfig, rate_hz: float, tr: TransmissionConfig) -> np.ndarray:
        row = np.zeros(N_LIMITS)
        row[L_MAX_RATE] = s.max_trunk_rate_rad_s
        row[L_MAX_STEP] = s.max_angle_step_rad
        row[L_CHECK_MIN_N] = s.force_check_min_n
        row[L_RATIO_MIN] = s.force_current_ratio_min
        row[L_RATIO_MAX] = s.force_current_ratio_max
        row[L_CHECK_TIME] = s.force_check_time_s
        row[L_SLACK_N] = s.slack_force_n
        row[L_TAUT_N] = s.taut_force_n
        row[L_MAX_TAKEUP] = s.max_takeup_m
        row[L_MAX_DF] = s.max_force_rate_n_s / rate_hz
        # nameplate transmission: N of cable force per A, m of cable per motor rad
        row[L_N_PER_A] = tr.torque_constant_nm_per_a * tr.gear_ratio / tr.pulley_radius_m
        # the motor's friction torque as cable force through the same transmission
        row[L_FRICTION_N] = s.force_check_coulomb_nm * tr.gear_ratio / tr.pulley_radius_m
        row[L_VISCOUS_N_S_PER_RAD] = s.force_check_viscous_nm_s_per_rad * tr.gear_ratio / tr.pulley_radius_m
        row[L_GAIN_MAX] = s.force_current_gain_max
        row[L_GAIN_MIN] = s.force_current_gain_min
        row[L_FRICTION_SPEED] = s.force_check_max_cable_speed_m_s * tr.gear_ratio / tr.pulley_radius_m
        row[L_M_PER_RAD] = tr.pulley_radius_m / tr.gear_ratio
        row[L_MAX_FORCE] = s.max_force_n
        row[L_ANGLE_MIN] = s.trunk_angle_min_rad
        row[L_ANGLE_MAX] = s.trunk_angle_max_rad
        row[L_IMU_TIMEOUT] = s.imu_timeout_s
        row[L_DRIVE_TIMEOUT] = s.drive_timeout_s
        row[L_COUNTER_LAG] = s.max_counter_lag
        row[L_FOLLOW_ERR] = s.follow_error_rad_s
        row[L_FOLLOW_TIME] = s.follow_time_s
        row[L_DT] = 1.0 / rate_hz
        return row

    def check(self, sensors: np.ndarray) -> int:
        return int(check(self.lim, self.v, sensors, self.detail, self.codes))

    def note(self, commands: np.ndarray) -> None:
        note_commands(self.v, commands)
