"""The simulated plant behind the :class:`~exo_cli.plant.base.Plant` interface.

:class:`SimPlant` holds a batch of plants (one per subject, or one per sweep variant), packs
their validated parameters into the kernel's matrices, draws every random quantity from the
seed (per-subject and per-cycle variability, sensor noise keys), and steps the compiled kernel
once per tick.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from exo_cli.config import to_dict
from exo_cli.plant.base import (
    FLAG_FAULT,
    S_COUNTER_LAG,
    S_DRIVE_AGE,
    S_DRIVE_FLAGS,
    S_FORCE,
    S_IMU_AGE,
    S_MOTOR_CURRENT,
    S_MOTOR_POSITION,
    S_MOTOR_VELOCITY,
    S_TRUNK_ACCELERATION,
    S_TRUNK_ANGLE,
    S_TRUNK_VELOCITY,
    Plant,
)
from exo_cli.plant.sim import kernel as K
from exo_cli.plant.sim.faults import SimFault
from exo_cli.plant.sim.params import SimParams
from exo_cli.protocol.schema import MotionConfig, TimingConfig


@dataclass(frozen=True)
class SimElement:
    """One plant of a batch: its parameters, its subject's motion and its seed."""

    params: SimParams
    motion: MotionConfig
    #: root seed of the run and the subject's index in the protocol: together they fix every
    #: random draw of this element, whatever batch it runs in
    seed: int
    subject_index: int


def element_rng(seed: int, subject_index: int) -> np.random.Generator:
    """The element's own generator (independent of the batch it runs in)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(subject_index)]))


def motion_tables(
    motion: MotionConfig, timing: TimingConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Start times of the motion cycles (n + 1 values) and their peak angles (n values).

    The subject starts each bend at its cue plus a reaction lag and a random jitter (SD
    ``cycle_time_sd_s / sqrt 2``, so that a cycle's duration has SD ``cycle_time_sd_s``); the
    peak angle varies from cycle to cycle (``design/plant.md``). A standing subject
    (``motion.kind = "stand"``, bench experiments) makes no bend: every start lies after the
    trial's end, so the trunk stays upright (the sensors still carry their noise).
    """
    n = timing.cycles
    if motion.kind == "stand":
        return np.full(n + 1, timing.duration_s + 1.0), np.zeros(n)
    cues = np.asarray(timing.cue_times_s())
    sd = motion.cycle_time_sd_s / math.sqrt(2.0)
    jitter = np.clip(rng.normal(0.0, sd, n + 1), -2.0 * sd, 2.0 * sd) if sd > 0 else np.zeros(n + 1)
    starts = cues + motion.reaction_s + jitter
    # the last motion must end before the trial does
    starts[-1] = min(starts[-1], timing.duration_s - 0.05)
    starts = np.maximum.accumulate(starts)
    peaks = motion.peak_angle_rad + motion.peak_angle_sd_rad * rng.standard_normal(n)
    peaks = np.clip(peaks, 0.2, 2.6)
    return starts, peaks


def pack_params(params: SimParams, motion: MotionConfig, timing: TimingConfig, rng: np.random.Generator) -> np.ndarray:
    """One row of the kernel's parameter matrix (see ``kernel.P_*``)."""
    m, d, c, i, imu, lc = (
        params.motor,
        params.drive,
        params.cable,
        params.interface,
        params.imu,
        params.load_cell,
    )
    p = np.zeros(K.N_PARAMS)
    p[K.P_KT] = m.torque_constant_nm_per_a
    p[K.P_J] = m.inertia_kg_m2
    p[K.P_VISC] = m.viscous_nm_s_per_rad
    p[K.P_COULOMB] = m.coulomb_nm
    p[K.P_WEPS] = m.friction_smoothing_rad_s
    p[K.P_GEAR] = m.gear_ratio
    p[K.P_RP] = m.pulley_radius_m
    p[K.P_ETA_D] = m.gear_efficiency_driving
    p[K.P_ETA_B] = m.gear_efficiency_backdriven
    p[K.P_BACKLASH_M] = m.backlash_rad * m.pulley_radius_m  # play at the pulley, as cable length
    p[K.P_DRIVE_DT] = 1.0 / d.loop_rate_hz
    p[K.P_NSUB] = params.integration.substeps_per_drive_period
    p[K.P_I_TAU] = 1.0 / (2.0 * math.pi * d.current_bandwidth_hz)
    p[K.P_I_MAX] = d.current_limit_a
    # velocity PI placed for the stated bandwidth on the rotor inertia: kp = J w_v / K_t
    w_v = 2.0 * math.pi * d.velocity_bandwidth_hz
    p[K.P_KPV] = m.inertia_kg_m2 * w_v / m.torque_constant_nm_per_a
    p[K.P_KIV] = p[K.P_KPV] * w_v * d.velocity_integral_ratio
    p[K.P_W_LIMIT] = d.velocity_limit_rad_s
    p[K.P_CAN_DELAY] = d.can_delay_s
    p[K.P_SENSOR_DELAY] = d.sensor_delay_s
    p[K.P_MU] = c.mu
    p[K.P_DELTA] = c.slip_distance_m
    p[K.P_KB] = c.stiffness_n_per_m
    p[K.P_T0] = c.pretension_n
    p[K.P_SLACK] = c.initial_slack_m
    p[K.P_K_LOW] = i.stiffness_low_n_per_m
    p[K.P_K_SCALE] = i.stiffness_scale
    p[K.P_STIFFEN] = i.stiffening_per_m
    p[K.P_C_INT] = i.damping_n_s_per_m
    p[K.P_GAMMA] = i.bending_ratio
    p[K.P_CPB] = i.cable_per_bend_m_per_rad
    p[K.P_IMU_RATE] = imu.rate_hz
    p[K.P_IMU_LAT] = imu.latency_s
    p[K.P_IMU_NOISE] = imu.angle_noise_rad
    # white gyro noise sampled at the frame rate: density x sqrt(rate / 2)
    p[K.P_GYRO_NOISE] = imu.gyro_noise_density * math.sqrt(imu.rate_hz / 2.0)
    p[K.P_ACC_NOISE] = imu.acceleration_noise_rad_s2
    p[K.P_IMU_OFFSET] = imu.mount_offset_rad
    # slowly varying fusion error: three sines below dynamic_error_hz, RMS = dynamic_error_rad
    weights = rng.uniform(0.5, 1.0, 3)
    weights *= imu.dynamic_error_rad * math.sqrt(2.0) / math.sqrt(np.sum(weights**2))
    freqs = 2.0 * math.pi * imu.dynamic_error_hz * rng.uniform(0.2, 1.0, 3)
    phases = rng.uniform(0.0, 2.0 * math.pi, 3)
    p[K.P_DYN_A1 : K.P_DYN_A3 + 1] = weights
    p[K.P_DYN_F1 : K.P_DYN_F3 + 1] = freqs
    p[K.P_DYN_P1 : K.P_DYN_P3 + 1] = phases
    p[K.P_LC_FS] = lc.full_scale_n
    p[K.P_LC_NOISE] = lc.noise_rms_n
    p[K.P_LC_OFFSET] = lc.offset_n
    p[K.P_LC_WARM_TAU] = lc.warm_up_tau_s
    p[K.P_LC_LSB] = 2.0 * lc.full_scale_n / 2.0**lc.resolution_bits
    tick_dt = 1.0 / timing.rate_hz
    p[K.P_LC_ALPHA] = 1.0 - math.exp(-2.0 * math.pi * lc.lowpass_hz * tick_dt) if lc.lowpass_hz > 0 else 1.0
    p[K.P_CURRENT_NOISE] = d.current_noise_a
    p[K.P_TICK_DT] = tick_dt
    p[K.P_BOTTOM_FRACTION] = motion.bottom_fraction
    p[K.P_PAUSE] = motion.pause_s
    # the unsmooth part of a real bend: four sines spread over 0.3 Hz to irregularity_hz
    w_irr = rng.uniform(0.5, 1.0, 4)
    w_irr *= motion.irregularity_rad * math.sqrt(2.0) / math.sqrt(np.sum(w_irr**2))
    lo, hi = min(0.3, motion.irregularity_hz), motion.irregularity_hz
    f_irr = 2.0 * math.pi * np.sort(rng.uniform(lo, hi, 4))
    p[K.P_IRR_A1 : K.P_IRR_A4 + 1] = w_irr
    p[K.P_IRR_F1 : K.P_IRR_F4 + 1] = f_irr
    p[K.P_IRR_P1 : K.P_IRR_P4 + 1] = rng.uniform(0.0, 2.0 * math.pi, 4)
    # settled thermal zero drift of this subject's load cell (drawn last: the draws above keep
    # their values whatever the drift model)
    drawn = lc.drift_bound_n * rng.uniform(-1.0, 1.0)
    p[K.P_LC_DRIFT] = drawn if lc.drift_n is None else lc.drift_n
    p[K.P_CYCLE_S] = timing.cycle_s
    # a gap between two cues longer than this is a cycle followed by a rest
    p[K.P_REST_GAP] = timing.cycle_s + 0.5 * timing.rest_s if timing.has_rests else math.inf
    return p


class SimPlant(Plant):
    """A batch of simulated plants (``design/plant.md``)."""

    kind = "sim"

    def __init__(
        self,
        elements: Sequence[SimElement],
        timing: TimingConfig,
        faults: Sequence[SimFault] = (),
        *,
        recorded: np.ndarray | None = None,
    ) -> None:
        """``recorded`` (batch x ticks x ``kernel.N_REC``, see ``kernel.R_*``) switches to the
        recorded-motion mode of a replay: the true trunk angle comes from its table (linear
        within a tick, like the prescribed motion), the IMU reports its recorded columns, and the
        sheath bend follows its cycle column. None: the prescribed motion (the default)."""
        if not elements:
            raise ValueError("a batch needs at least one element")
        self.faults = list(faults)
        self._held: dict[int, np.ndarray] = {}
        self._physical_done: set[int] = set()
        self.elements = list(elements)
        self.batch = len(self.elements)
        self.timing = timing
        self.rate_hz = timing.rate_hz
        tick_dt = 1.0 / timing.rate_hz
        n = timing.cycles
        self.p = np.zeros((self.batch, K.N_PARAMS))
        self.starts = np.zeros((self.batch, n + 1))
        self.peaks = np.zeros((self.batch, n))
        self.bends = np.zeros((self.batch, n))
        self.keys = np.zeros(self.batch, dtype=np.uint64)
        for b, el in enumerate(self.elements):
            drive_dt = 1.0 / el.params.drive.loop_rate_hz
            if abs(tick_dt / drive_dt - round(tick_dt / drive_dt)) > 1e-9:
                raise ValueError("the drive loop rate must be a multiple of the control rate")
            rng = element_rng(el.seed, el.subject_index)
            self.keys[b] = np.uint64(rng.integers(0, 2**63))
            self.starts[b], self.peaks[b] = motion_tables(el.motion, timing, rng)
            var = el.params.cable.sheath_bend_cycle_variation
            self.bends[b] = el.params.cable.sheath_bend_rad * rng.uniform(1.0 - var, 1.0 + var, n)
            self.p[b] = pack_params(el.params, el.motion, timing, rng)
        if recorded is None:
            self.rec = np.zeros((self.batch, 0, K.N_REC))
        else:
            self.rec = np.ascontiguousarray(recorded, dtype=np.float64)
            if self.rec.ndim != 3 or self.rec.shape[0] != self.batch or self.rec.shape[2] != K.N_REC:
                raise ValueError("recorded motion must be batch x ticks x kernel.N_REC")
        self.x = np.zeros((self.batch, K.N_STATE))
        self.queue = np.zeros((self.batch, K.QUEUE, 3))
        K.initial_state(self.p, self.x, self.bends)
        # the load-cell filter starts settled on what it reads at rest
        self.x[:, K.X_LCF] = self.p[:, K.P_LC_OFFSET]
        self.hist = np.zeros((self.batch, K.QUEUE, K.N_HIST))
        K.init_history(self.p, self.x, self.keys, self.hist)

    # --- Plant interface ------------------------------------------------------------------
    def read(self, sensors: np.ndarray) -> None:
        K.read_sensors(self.p, self.x, self.starts, self.peaks, self.keys, self.hist, sensors, self.rec)
        if self.faults:
            self._sensor_faults(sensors)

    def command(self, commands: np.ndarray) -> None:
        K.push_command(self.x, self.queue, commands)

    def advance(self) -> None:
        if self.faults:
            self._physical_faults()
        K.advance(self.p, self.x, self.queue, self.starts, self.peaks, self.bends, self.keys, self.hist, self.rec)

    def safe_stop(self, b: int | None = None) -> None:
        # a mode-0 frame sent now, ahead of any command still in flight: the drive applies it
        # after the transport delay like any other frame, and nothing queued before it counts
        rows = slice(None) if b is None else slice(b, b + 1)
        self.queue[rows, :, 0] = 0.0
        self.queue[rows, :, 1:] = 0.0

    def read_truth(self, truth: np.ndarray) -> bool:
        K.read_truth(self.p, self.x, self.starts, self.peaks, truth, self.rec)
        return True

    def kernel_arrays(self) -> tuple[np.ndarray, ...] | None:
        """The arrays the kernel steps (``read``, ``command``, ``read_truth`` and ``advance`` are
        these calls and nothing more), for a loop that runs many ticks in one compiled call
        (``exo_cli.run.sim_block``). None with injected faults, or in a subclass that changes
        what a tick does: then every tick goes through the methods."""
        cls = type(self)
        plain = all(getattr(cls, m) is getattr(SimPlant, m) for m in ("read", "command", "advance", "read_truth"))
        if self.faults or not plain:
            return None
        return (self.p, self.x, self.queue, self.starts, self.peaks, self.bends, self.keys, self.hist, self.rec)

    # --- injected faults (exo_cli.plant.sim.faults) --------------------------------------------
    def _targets(self, f: SimFault) -> range | list[int]:
        return range(self.batch) if f.element is None else [f.element]

    def _sensor_faults(self, sensors: np.ndarray) -> None:
        t = float(self.x[0, K.X_T])
        for i, f in enumerate(self.faults):
            if t < f.at_s:
                continue
            for b in self._targets(f):
                row = sensors[b]
                if f.kind in ("drive-dropout", "imu-dropout", "imu-freeze"):
                    held = self._held.setdefault(i * 1000 + b, row.copy())
                    if f.kind == "drive-dropout":
                        cols = [
                            S_FORCE,
                            S_MOTOR_CURRENT,
                            S_MOTOR_VELOCITY,
                            S_MOTOR_POSITION,
                            S_DRIVE_FLAGS,
                            S_COUNTER_LAG,
                        ]
                        row[cols] = held[cols]
                        row[S_DRIVE_AGE] = held[S_DRIVE_AGE] + t - f.at_s
                    else:
                        cols = [S_TRUNK_ANGLE, S_TRUNK_VELOCITY, S_TRUNK_ACCELERATION]
                        row[cols] = held[cols]
                        row[S_IMU_AGE] = held[S_IMU_AGE] + t - f.at_s
                elif f.kind == "imu-noise":
                    rng = np.random.default_rng([int(self.x[b, K.X_TICK]), b, 7])
                    row[S_TRUNK_ANGLE] += f.value * rng.standard_normal()
                elif f.kind == "imu-nan":
                    row[S_TRUNK_ANGLE] = np.nan
                elif f.kind == "force-nan":
                    row[S_FORCE] = np.nan
                elif f.kind == "force-spike":
                    row[S_FORCE] += f.value
                elif f.kind == "load-cell-drift":
                    row[S_FORCE] += f.value * (t - f.at_s)
                elif f.kind == "load-cell-saturation":
                    row[S_FORCE] = self.p[b, K.P_LC_FS]

    def _physical_faults(self) -> None:
        t = float(self.x[0, K.X_T])
        for i, f in enumerate(self.faults):
            if t < f.at_s or i in self._physical_done:
                continue
            if f.kind not in ("cable-slack", "cable-break", "drive-fault", "drive-ignores"):
                continue
            self._physical_done.add(i)
            for b in self._targets(f):
                if f.kind == "cable-slack":
                    # the cable slips at its anchor: as if the pulley had paid out VALUE metres
                    self.x[b, K.X_XP] -= f.value
                    self.x[b, K.X_Q] -= f.value * self.p[b, K.P_GEAR] / self.p[b, K.P_RP]
                elif f.kind == "cable-break":
                    self.p[b, K.P_KB] = 1e-9
                    self.p[b, K.P_T0] = 0.0
                elif f.kind == "drive-fault":
                    self.inject_fault(b, FLAG_FAULT)
                elif f.kind == "drive-ignores":
                    self.x[b, K.X_IGNORE] = 1.0

    def inject_fault(self, b: int, flags: int) -> None:
        """Set drive fault flags on element ``b`` (the drive then disables itself)."""
        self.x[b, K.X_FAULT_FLAGS] = float(flags)

    def describe(self) -> dict[str, Any]:
        return {
            "faults": [vars(f) for f in self.faults],
            "elements": [
                {
                    "params": to_dict(el.params),
                    "motion": to_dict(el.motion),
                    "seed": el.seed,
                    "subject_index": el.subject_index,
                    "motion_starts_s": self.starts[b].tolist(),
                    "peak_angles_rad": self.peaks[b].tolist(),
                    "sheath_bends_rad": self.bends[b].tolist(),
                }
                for b, el in enumerate(self.elements)
            ],
        }
