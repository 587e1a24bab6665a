"""The controller object: validated configuration in, compiled batch step out."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from exo_cli.control import kernel as K
from exo_cli.control import reference as R
from exo_cli.plant.base import C_CURRENT_REF, C_MODE, C_VELOCITY_REF, MODE_VELOCITY
from exo_cli.protocol.schema import ControllerConfig, SafetyConfig, TimingConfig


def pack_controller(cfg: ControllerConfig, safety: SafetyConfig, rate_hz: float) -> np.ndarray:
    """One row of the controller's parameter matrix (see ``kernel.Q_*``)."""
    q = np.zeros(K.N_QPARAMS)
    q[K.Q_MODE] = K.MODE_OPEN_LOOP if cfg.mode == "open-loop" else K.MODE_CLOSED_LOOP
    j, b, k = cfg.impedance.force_gains()
    q[K.Q_J], q[K.Q_B], q[K.Q_K] = j, b, k
    q[K.Q_PROFILE] = K.PROFILE_SINE if cfg.impedance.stiffness_profile == "sine" else K.PROFILE_LINEAR
    q[K.Q_THETA_REF] = cfg.impedance.theta_ref_rad
    q[K.Q_F_LIMIT] = safety.force_ref_limit_n
    pid = cfg.pid
    q[K.Q_KP] = pid.kp_rad_s_per_n
    q[K.Q_KI] = pid.ki_rad_s2_per_n
    q[K.Q_KD] = pid.kd_rad_per_n
    q[K.Q_D_TAU] = 1.0 / (2.0 * math.pi * pid.derivative_filter_hz)
    q[K.Q_U_LIMIT] = pid.output_limit_rad_s
    q[K.Q_SLACK_N] = pid.slack_force_n
    q[K.Q_MIN_TENSION_N] = min(pid.min_tension_n, safety.force_ref_limit_n)
    q[K.Q_DT] = 1.0 / rate_hz
    tr = cfg.transmission
    q[K.Q_GEAR] = tr.gear_ratio
    q[K.Q_RP] = tr.pulley_radius_m
    q[K.Q_KT] = tr.torque_constant_nm_per_a
    q[K.Q_I_LIMIT] = tr.current_limit_a
    return q


class Controller:
    """Virtual impedance (or a prescribed bench reference) + PID force loop for a batch of
    plants. Allocation-free per tick."""

    def __init__(
        self,
        configs: Sequence[ControllerConfig],
        safety: Sequence[SafetyConfig],
        rate_hz: float,
        timing: TimingConfig | None = None,
    ) -> None:
        self.batch = len(configs)
        self.configs = list(configs)
        self.q = np.stack([pack_controller(c, s, rate_hz) for c, s in zip(configs, safety, strict=True)])
        self.r = np.zeros((self.batch, K.N_RSTATE))
        self.force_ref = np.zeros(self.batch)
        #: the prescribed references, one row per plant (impedance rows: kind 0, unused)
        self.ref = np.zeros((self.batch, R.N_REF))
        self._needs_clock = any(c.reference.kind != "impedance" for c in configs)
        if timing is not None:
            self.use_timing(timing)

    def use_timing(self, timing: TimingConfig) -> None:
        """Lay the prescribed references on the protocol clock of ``timing`` (the control loop
        does this before its first tick)."""
        self.ref = np.stack([R.pack_reference(c.reference, timing) for c in self.configs])
        self._needs_clock = False

    def reset(self) -> None:
        K.reset(self.r)

    def pay_out(self, cable_speed_m_s: float, commands: np.ndarray) -> None:
        """Velocity-mode commands that pay cable out at ``cable_speed_m_s`` through the nameplate
        transmission (the rest's unloading before a re-zero; the force reference is 0)."""
        commands[:, C_MODE] = MODE_VELOCITY
        commands[:, C_VELOCITY_REF] = -abs(cable_speed_m_s) * self.q[:, K.Q_GEAR] / self.q[:, K.Q_RP]
        commands[:, C_CURRENT_REF] = 0.0
        self.force_ref[:] = 0.0

    def step(self, sensors: np.ndarray, ramp: float, commands: np.ndarray, t_s: float = 0.0) -> None:
        """Compute this tick's force reference and drive commands from the sensor sample
        (``t_s``: protocol time of the tick, for a prescribed reference)."""
        if self._needs_clock:
            raise RuntimeError("a prescribed reference needs the protocol clock: call use_timing first")
        K.step(self.q, self.r, sensors, ramp, commands, self.force_ref, t_s, self.ref)
