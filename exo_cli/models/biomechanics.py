"""Static sagittal model of the L5/S1 disc with exoskeleton assistance: eq. 9-11, corrected.

The pure equations (:func:`erector_force_eq9`, :func:`compression_eq10`, :func:`shear_eq11`)
take their levers and angle as given, as printed in Sec. IV-A. :func:`spine_loads` applies the
corrections of models.md:

1. D_body and D_load are horizontal: lever length x sin(trunk angle), not constants.
2. The disc angle alpha (L5/S1 disc normal from vertical) is carried apart from the trunk
   angle theta; it defaults to theta, the paper's single angle.
3. F_exo acts perpendicular to the back; when alpha differs from theta it is projected onto the
   disc axes: -F_exo cos(theta - alpha) on the shear axis, -F_exo sin(theta - alpha) on the
   compression axis (both reduce to eq. 10-11 when alpha = theta).
4. F_e is clipped at 0 (a muscle only pulls); the clipped samples are reported.
5. The lumped F_e of eq. 9 (thousands of N) is never compared with the paper's 33.5 N mean
   per-fascicle force of its detailed model.
6. Peak reductions are reported both at the same instant and peak to peak.
7. Cable tension T, force on the back F_exo = ratio x T, and L5/S1 moment F_exo D_exo are kept
   apart (:class:`~exo_cli.models.params.Transmission`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from exo_cli.errors import ConfigError
from exo_cli.models.params import AssistProfile, BodyParams, Transmission

Array = NDArray[np.float64]


# --- the equations as published -------------------------------------------------------------


def erector_force_eq9(
    f_exo_n: ArrayLike,
    d_exo_m: float,
    m_load_kg: float,
    d_load_m: ArrayLike,
    m_body_kg: float,
    d_body_m: ArrayLike,
    d_e_m: float,
    g_m_s2: float,
) -> Array:
    """Eq. 9: F_e D_e = -F_exo D_exo + m_load g D_load + m_body g D_body (unclipped F_e)."""
    moment = (
        -np.asarray(f_exo_n, dtype=float) * d_exo_m
        + m_load_kg * g_m_s2 * np.asarray(d_load_m, dtype=float)
        + m_body_kg * g_m_s2 * np.asarray(d_body_m, dtype=float)
    )
    return np.asarray(moment / d_e_m, dtype=float)


def compression_eq10(
    f_e_n: ArrayLike, m_body_kg: float, m_load_kg: float, angle_rad: ArrayLike, g_m_s2: float
) -> Array:
    """Eq. 10: F_p = F_e + (m_body + m_load) g cos(angle); angle = disc normal from vertical."""
    return np.asarray(
        np.asarray(f_e_n, dtype=float) + (m_body_kg + m_load_kg) * g_m_s2 * np.cos(np.asarray(angle_rad, dtype=float)),
        dtype=float,
    )


def shear_eq11(
    f_exo_shear_n: ArrayLike,
    m_body_kg: float,
    m_load_kg: float,
    angle_rad: ArrayLike,
    g_m_s2: float,
) -> Array:
    """Eq. 11: F_s = -F_exo + (m_body + m_load) g sin(angle)."""
    return np.asarray(
        -np.asarray(f_exo_shear_n, dtype=float)
        + (m_body_kg + m_load_kg) * g_m_s2 * np.sin(np.asarray(angle_rad, dtype=float)),
        dtype=float,
    )


def trunk_torque_eq13(cable_force_n: ArrayLike, r1_m: float) -> Array:
    """Eq. 13 read backwards: T_r = F_r r1, the torque the paper's controller assigns a cable force.

    With r1 = 21-30 mm, 200 N is 4-6 Nm, against the 60-90 Nm eq. 9 asks of the exo at
    D_exo = 0.35 m (models.md point 7): the paper's eq. 13 and its Sec. IV disagree on what the
    cable force does. :class:`Transmission` makes the reading explicit.
    """
    if r1_m <= 0:
        raise ConfigError("eq. 13 needs a positive cable offset r1.")
    return np.asarray(np.asarray(cable_force_n, dtype=float) * r1_m, dtype=float)


# --- the corrected model -------------------------------------------------------------------


def horizontal_levers_m(trunk_angle_rad: ArrayLike, body: BodyParams) -> tuple[Array, Array]:
    """models.md point 1: D_body = l_com sin(theta), D_load = l_load sin(theta)."""
    s = np.sin(np.asarray(trunk_angle_rad, dtype=float))
    return body.com_distance_m * s, body.load_distance_m * s


def exo_force_n(cable_tension_n: ArrayLike, transmission: Transmission) -> Array:
    """Force on the back from cable tension (models.md point 7); the cable never pushes."""
    t = np.maximum(np.asarray(cable_tension_n, dtype=float), 0.0)
    return np.asarray(transmission.exo_force_per_tension * t, dtype=float)


@dataclass(frozen=True)
class SpineLoads:
    """L5/S1 loads over a set of instants (arrays of one shape)."""

    trunk_angle_rad: Array
    disc_angle_rad: Array
    f_exo_n: Array
    exo_moment_nm: Array  # F_exo D_exo about L5/S1
    gravity_moment_nm: Array  # m_load g D_load + m_body g D_body
    erector_unclipped_n: Array  # eq. 9 as solved
    erector_n: Array  # clipped at 0 (models.md point 4)
    compression_n: Array
    shear_n: Array

    @property
    def clipped(self) -> NDArray[np.bool_]:
        """Where the assistance exceeds the gravity moment and eq. 9 asks a muscle to push."""
        return np.asarray(self.erector_unclipped_n < 0.0)


def spine_loads(
    trunk_angle_rad: ArrayLike,
    f_exo_n: ArrayLike,
    body: BodyParams | None = None,
    disc_angle_rad: ArrayLike | None = None,
) -> SpineLoads:
    """Eq. 9-11 with the corrections of models.md, vectorised over instants."""
    b = body or BodyParams()
    theta = np.asarray(trunk_angle_rad, dtype=float)
    f_exo = np.broadcast_to(np.asarray(f_exo_n, dtype=float), theta.shape).astype(float)
    if np.any(f_exo < 0):
        raise ConfigError("the force on the back F_exo must be zero or positive.")
    alpha = (
        theta
        if disc_angle_rad is None
        else np.broadcast_to(np.asarray(disc_angle_rad, dtype=float), theta.shape).astype(float)
    )
    d_body, d_load = horizontal_levers_m(theta, b)
    m_body, m_load, g = b.upper_mass_kg, b.load_mass_kg, b.gravity_m_s2
    raw = erector_force_eq9(f_exo, b.exo_arm_m, m_load, d_load, m_body, d_body, b.erector_arm_m, g)
    f_e = np.maximum(raw, 0.0)
    off = theta - alpha  # models.md point 3: F_exo is perpendicular to the back, not the disc
    compression = compression_eq10(f_e, m_body, m_load, alpha, g) - f_exo * np.sin(off)
    shear = shear_eq11(f_exo * np.cos(off), m_body, m_load, alpha, g)
    return SpineLoads(
        trunk_angle_rad=theta,
        disc_angle_rad=np.asarray(alpha, dtype=float),
        f_exo_n=f_exo,
        exo_moment_nm=f_exo * b.exo_arm_m,
        gravity_moment_nm=g * (m_load * d_load + m_body * d_body),
        erector_unclipped_n=raw,
        erector_n=f_e,
        compression_n=np.asarray(compression, dtype=float),
        shear_n=np.asarray(shear, dtype=float),
    )


def peak_compression_static(body: BodyParams | None = None) -> tuple[float, float]:
    """Closed form of the unassisted peak of F_p over theta (alpha = theta, no clipping).

    F_p = (M / D_e) sin(theta) + W cos(theta) peaks at sqrt((M/D_e)^2 + W^2), at
    theta = atan(M / (D_e W)); M the gravity moment at 90 deg, W the weight above L5/S1.
    Returns (peak N, angle rad). No trajectory of the static model can exceed it.
    """
    b = body or BodyParams()
    m90 = b.gravity_m_s2 * (b.upper_mass_kg * b.com_distance_m + b.load_mass_kg * b.load_distance_m)
    w = (b.upper_mass_kg + b.load_mass_kg) * b.gravity_m_s2
    a = m90 / b.erector_arm_m
    return math.hypot(a, w), math.atan2(a, w)


# --- quasi-static replays -------------------------------------------------------------------


def raised_cosine_trajectory(time_s: ArrayLike, start_angle_rad: float, duration_s: float) -> Array:
    """Trunk from ``start`` to 0 over ``duration`` with zero velocity at both ends.

    models.md gives only the end points (110 deg to 0 in 4 s); the raised cosine is the smooth
    choice, and it reproduces models.md's 339 N assisted shear peak (a linear ramp gives 325 N).
    """
    t = np.clip(np.asarray(time_s, dtype=float) / duration_s, 0.0, 1.0)
    return np.asarray(start_angle_rad * 0.5 * (1.0 + np.cos(np.pi * t)), dtype=float)


def cosine_assistance_n(time_s: ArrayLike, peak_force_n: float, duration_s: float) -> Array:
    """Sec. IV-B: peak at 0 s, cosine down to 0 at ``duration``: 250 cos(pi t / 8) for 4 s."""
    t = np.clip(np.asarray(time_s, dtype=float), 0.0, duration_s)
    return np.asarray(peak_force_n * np.cos(np.pi * t / (2.0 * duration_s)), dtype=float)


@dataclass(frozen=True)
class Reduction:
    """Peak of one quantity without and with assistance, compared two ways (models.md point 6)."""

    quantity: str
    peak_without: float
    time_peak_without_s: float
    peak_with: float
    time_peak_with_s: float
    with_at_peak_without: float  # assisted value at the instant of the unassisted peak

    @property
    def peak_to_peak_pct(self) -> float:
        """(max without - max with) / max without: the paper's reading (peaks at other times)."""
        return _pct(self.peak_without, self.peak_with)

    @property
    def same_instant_pct(self) -> float:
        """Reduction at the instant of the unassisted peak."""
        return _pct(self.peak_without, self.with_at_peak_without)

    def as_dict(self) -> dict[str, float | str]:
        return {
            "quantity": self.quantity,
            "peak_without_n": self.peak_without,
            "time_peak_without_s": self.time_peak_without_s,
            "peak_with_n": self.peak_with,
            "time_peak_with_s": self.time_peak_with_s,
            "with_at_peak_without_n": self.with_at_peak_without,
            "peak_to_peak_pct": self.peak_to_peak_pct,
            "same_instant_pct": self.same_instant_pct,
        }


def _pct(without: float, with_: float) -> float:
    return 100.0 * (without - with_) / without if without > 0 else float("nan")


def reduction(quantity: str, time_s: Array, without: Array, with_: Array) -> Reduction:
    """Peak-to-peak and same-instant comparison of one loaded quantity."""
    if time_s.size == 0:
        raise ConfigError("a replay needs at least one sample.")
    i0 = int(np.argmax(without))
    i1 = int(np.argmax(with_))
    return Reduction(
        quantity=quantity,
        peak_without=float(without[i0]),
        time_peak_without_s=float(time_s[i0]),
        peak_with=float(with_[i1]),
        time_peak_with_s=float(time_s[i1]),
        with_at_peak_without=float(with_[i0]),
    )


QUANTITIES = (("compression", "compression_n"), ("shear", "shear_n"), ("erector", "erector_n"))


@dataclass(frozen=True)
class Replay:
    """Loads along one trajectory, without and with assistance, and their reductions."""

    time_s: Array
    without: SpineLoads
    with_: SpineLoads
    reductions: dict[str, Reduction]

    @property
    def clipped_samples(self) -> int:
        return int(np.count_nonzero(self.with_.clipped))


def replay(
    time_s: ArrayLike,
    trunk_angle_rad: ArrayLike,
    f_exo_n: ArrayLike,
    body: BodyParams | None = None,
    disc_angle_rad: ArrayLike | None = None,
) -> Replay:
    """Quasi-static replay: eq. 9-11 at each instant, with F_exo and with none."""
    t = np.asarray(time_s, dtype=float)
    theta = np.asarray(trunk_angle_rad, dtype=float)
    if t.shape != theta.shape or t.ndim != 1:
        raise ConfigError("time and trunk angle must be 1-D arrays of one length.")
    without = spine_loads(theta, 0.0, body, disc_angle_rad)
    with_ = spine_loads(theta, f_exo_n, body, disc_angle_rad)
    reds = {name: reduction(name, t, getattr(without, attr), getattr(with_, attr)) for name, attr in QUANTITIES}
    return Replay(time_s=t, without=without, with_=with_, reductions=reds)


def replay_paper_lift(
    body: BodyParams | None = None,
    profile: AssistProfile | None = None,
    n_samples: int = 4001,
) -> Replay:
    """The paper's simulated lift (Sec. IV-B): trunk 110 deg -> 0 in 4 s, 250 cos(pi t/8) N."""
    p = profile or AssistProfile()
    t = np.linspace(0.0, p.duration_s, n_samples)
    theta = raised_cosine_trajectory(t, p.start_angle_rad, p.duration_s)
    f_exo = cosine_assistance_n(t, p.peak_force_n, p.duration_s)
    return replay(t, theta, f_exo, body)


@dataclass(frozen=True)
class CycleRelief:
    """Predicted L5/S1 relief over one recorded cycle."""

    cycle: int
    n_samples: int
    peak_tension_n: float
    peak_f_exo_n: float
    peak_exo_moment_nm: float
    reductions: dict[str, Reduction]
    mean_compression_without_n: float
    mean_compression_with_n: float
    clipped_samples: int

    @property
    def mean_compression_pct(self) -> float:
        return _pct(self.mean_compression_without_n, self.mean_compression_with_n)


@dataclass(frozen=True)
class RecordedRelief:
    """Relief predicted from a recorded trunk angle and cable tension, per cycle and pooled."""

    transmission: Transmission
    cycles: list[CycleRelief]
    pooled: CycleRelief  # all in-cycle samples together (cycle = -1 marks "pooled")
    replay: Replay  # the in-cycle samples


def _relief(cycle: int, time_s: Array, tension: Array, rep: Replay) -> CycleRelief:
    return CycleRelief(
        cycle=cycle,
        n_samples=int(time_s.size),
        peak_tension_n=float(np.max(tension)),
        peak_f_exo_n=float(np.max(rep.with_.f_exo_n)),
        peak_exo_moment_nm=float(np.max(rep.with_.exo_moment_nm)),
        reductions=rep.reductions,
        mean_compression_without_n=float(np.mean(rep.without.compression_n)),
        mean_compression_with_n=float(np.mean(rep.with_.compression_n)),
        clipped_samples=rep.clipped_samples,
    )


def replay_recorded(
    time_s: ArrayLike,
    trunk_angle_rad: ArrayLike,
    cable_tension_n: ArrayLike,
    cycle: ArrayLike,
    body: BodyParams | None = None,
    transmission: Transmission | None = None,
    disc_angle_scale: float = 1.0,
) -> RecordedRelief:
    """Predicted relief from a recorded trial: the recorded trunk angle, and the recorded cable
    tension converted to the force on the back through ``transmission``, against no assistance
    on the same motion. Only samples inside cycles (cycle >= 0) count. The disc angle is
    ``disc_angle_scale`` x the trunk angle (models.md point 2; default equal)."""
    tr = transmission or Transmission()
    t = np.asarray(time_s, dtype=float)
    theta = np.asarray(trunk_angle_rad, dtype=float)
    tension = np.asarray(cable_tension_n, dtype=float)
    cyc = np.asarray(cycle)
    if not (t.shape == theta.shape == tension.shape == cyc.shape) or t.ndim != 1:
        raise ConfigError("time, trunk angle, cable force and cycle must be 1-D of one length.")
    inside = cyc >= 0
    if not np.any(inside):
        raise ConfigError("the recording has no samples inside a stoop cycle (cycle >= 0).")
    ok = inside & np.isfinite(theta) & np.isfinite(tension)
    f_exo = exo_force_n(tension, tr)
    cycles = []
    for k in np.unique(cyc[ok]):
        m = ok & (cyc == k)
        rep = replay(t[m], theta[m], f_exo[m], body, disc_angle_scale * theta[m])
        cycles.append(_relief(int(k), t[m], tension[m], rep))
    pooled_rep = replay(t[ok], theta[ok], f_exo[ok], body, disc_angle_scale * theta[ok])
    pooled = _relief(-1, t[ok], tension[ok], pooled_rep)
    return RecordedRelief(transmission=tr, cycles=cycles, pooled=pooled, replay=pooled_rep)
