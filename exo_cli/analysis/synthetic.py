"""Synthetic stoop trials that look like the paper's (Sec. VI), for tests, benchmarks and docs.

Not a plant model (that is :mod:`exo_cli.plant.sim`): closed-form signals with known properties.
Each 8 s cycle (4 s flexion + 4 s extension, paper Sec. VI) has a raised-cosine trunk angle
peaking near 1.8 rad; ``force_ref`` follows the paper's eq. (14), ``F_r = 200 sin(theta) +
20 dtheta/dt`` (clipped at 0: a cable cannot push); ``force`` lags it slightly with noise; the
motor current shows a Bowden-cable hysteresis loop, higher while loading (capstan-like friction
``mu``) than while unloading.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from exo_cli.trial.schema import STATUS_COMPLETE, STATUS_RUNNING


@dataclass(frozen=True)
class SyntheticSpec:
    """Parameters of one synthetic trial (defaults: the paper's protocol and controller)."""

    cycles: int = 10
    period_s: float = 8.0
    rate_hz: float = 1000.0
    lead_s: float = 1.0  # standing still before the first cycle (cycle = -1)
    tail_s: float = 1.0  # and after the last
    peak_angle_rad: float = 1.8
    angle_spread: float = 0.05  # cycle-to-cycle relative spread of the peak angle
    stiffness_n: float = 200.0  # paper eq. (14)
    damping_ns: float = 20.0  # paper eq. (14)
    lag_s: float = 0.02  # force lags force_ref by this much
    force_noise_n: float = 2.0
    angle_noise_rad: float = 0.002
    current_per_n: float = 0.02  # A per N of cable force (motor + gear + pulley)
    friction_mu: float = 0.15  # loading current x (1 + mu), unloading x (1 - mu)
    current_noise_a: float = 0.02
    control_mode: str = "closed-loop"
    subject: str = "S1"
    seed: int = 0


def synthetic_signals(spec: SyntheticSpec = SyntheticSpec()) -> dict[str, np.ndarray]:
    """The ``/signals`` channels of a synthetic trial (see the module docstring)."""
    rng = np.random.default_rng(spec.seed)
    dt = 1.0 / spec.rate_hz
    n_cycle = round(spec.period_s * spec.rate_hz)
    n_lead = round(spec.lead_s * spec.rate_hz)
    n_tail = round(spec.tail_s * spec.rate_hz)
    n = n_lead + spec.cycles * n_cycle + n_tail
    time = np.arange(n) * dt
    cycle = np.full(n, -1, dtype=np.int32)
    phase = np.full(n, -1, dtype=np.int8)
    theta = np.zeros(n)
    peaks = spec.peak_angle_rad * (1.0 + spec.angle_spread * rng.standard_normal(spec.cycles))
    u = np.arange(n_cycle) / n_cycle  # 0 .. 1 within a cycle
    for k in range(spec.cycles):
        sl = slice(n_lead + k * n_cycle, n_lead + (k + 1) * n_cycle)
        theta[sl] = 0.5 * peaks[k] * (1.0 - np.cos(2.0 * np.pi * u))
        cycle[sl] = k
        phase[sl] = np.where(u < 0.5, 0, 1)
    dtheta = np.gradient(theta, dt)
    ddtheta = np.gradient(dtheta, dt)
    theta_meas = theta + spec.angle_noise_rad * rng.standard_normal(n)
    force_ref = np.maximum(0.0, spec.stiffness_n * np.sin(theta_meas) + spec.damping_ns * dtheta)
    lag = round(spec.lag_s * spec.rate_hz)
    lagged = np.concatenate([np.zeros(lag), force_ref[: n - lag]]) if lag else force_ref.copy()
    force = np.maximum(0.0, lagged + spec.force_noise_n * rng.standard_normal(n))
    dforce = np.gradient(lagged, dt)
    direction = np.tanh(dforce / 5.0)  # +1 loading, -1 unloading, smooth through 0
    current = spec.current_per_n * lagged * (1.0 + spec.friction_mu * direction)
    current = current + spec.current_noise_a * rng.standard_normal(n)
    return {
        "time": time,
        "trunk_angle": theta_meas,
        "trunk_velocity": dtheta,
        "trunk_acceleration": ddtheta,
        "force_ref": force_ref,
        "force": force,
        "motor_current": current,
        "motor_velocity": dforce * 0.01,
        "velocity_ref": dforce * 0.01,
        "motor_position": np.cumsum(dforce * 0.01) * dt,
        "current_ref": np.zeros(n) if spec.control_mode == "closed-loop" else current,
        "cycle": cycle,
        "phase": phase,
    }


def synthetic_attrs(spec: SyntheticSpec = SyntheticSpec(), **overrides: Any) -> dict[str, Any]:
    """Root attributes of a synthetic trial; ``config_json`` holds the stiffness gain where the
    analysis looks for it (``controller.impedance.stiffness_n``)."""
    config = {
        "controller": {"impedance": {"stiffness_n": spec.stiffness_n, "damping_ns": spec.damping_ns}},
        "synthetic": True,
    }
    attrs: dict[str, Any] = {
        "software_version": "synthetic",
        "created_utc": "2024-01-01T00:00:00Z",
        "plant": "sim",
        "subject": spec.subject,
        "load_kg": 15.0,
        "control_mode": spec.control_mode,
        "rate_hz": spec.rate_hz,
        "protocol_toml": "# synthetic trial\n",
        "config_json": json.dumps(config),
        "seed": spec.seed,
    }
    attrs.update(overrides)
    return attrs


def write_synthetic_trial(
    path: str | Path,
    spec: SyntheticSpec = SyntheticSpec(),
    *,
    status: str = STATUS_COMPLETE,
    cut_at_s: float | None = None,
    overwrite: bool = False,
    **attr_overrides: Any,
) -> Path:
    """Write a synthetic trial file. ``status="running"`` with ``cut_at_s`` imitates a writer
    that died at that time (the file ends there and keeps status ``running``)."""
    from exo_cli.trial.writer import write_trial_file

    signals = synthetic_signals(spec)
    if cut_at_s is not None:
        keep = round(cut_at_s * spec.rate_hz)
        signals = {k: v[:keep] for k, v in signals.items()}
    return write_trial_file(
        path,
        synthetic_attrs(spec, **attr_overrides),
        signals,
        status=status if status != STATUS_COMPLETE or cut_at_s is None else STATUS_RUNNING,
        overwrite=overwrite,
    )
