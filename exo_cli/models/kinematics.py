"""Kinematics of the continuum mechanism: eq. 1-3 of the paper, range of motion, steerability.

Frames follow Sec. III-A: z along the column, a sagittal rotation phi about x, a frontal
rotation theta about y and a transverse rotation psi about z per joint. Angles in rad, lengths
in m. The steerability model (cable displacement against bending) is given twice, as
models.md asks: the geometric rigid-joint chord model, and a map calibrated through the
published points, because the published points are not linear and the chord model is.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from exo_cli.errors import ConfigError
from exo_cli.models.params import DiscDesign, RomRequirements, SteerCalibration

Array = NDArray[np.float64]


# --- eq. 1-2: homogeneous transforms -------------------------------------------------------


def rot_x(angle_rad: float) -> Array:
    """4x4 rotation about x (sagittal plane rotation of Sec. III-A)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]], dtype=float)


def rot_y(angle_rad: float) -> Array:
    """4x4 rotation about y (frontal plane rotation)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]], dtype=float)


def rot_z(angle_rad: float) -> Array:
    """4x4 rotation about z (transverse plane rotation)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], dtype=float)


def tran(vector_m: ArrayLike) -> Array:
    """4x4 translation by a 3-vector."""
    t = np.eye(4)
    t[:3, 3] = np.asarray(vector_m, dtype=float).reshape(3)
    return t


def disc_transform_eq1(phi_rad: float, theta_rad: float, psi_rad: float, spacing_m: float) -> Array:
    """Eq. 1: T_{i+1} = Rot_x(phi) Rot_y(theta) Rot_z(psi) Tran(l), l = (0, 0, l)."""
    return rot_x(phi_rad) @ rot_y(theta_rad) @ rot_z(psi_rad) @ tran((0.0, 0.0, spacing_m))


def _per_joint(values: float | Sequence[float] | Array, n: int, name: str) -> Array:
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise ConfigError(f"'{name}' must be one angle or {n} angles, got shape {arr.shape}.")
    return arr


@dataclass(frozen=True)
class Pose:
    """Result of eq. 2: every disc frame (base first) and the end-effector frame {E}."""

    frames: Array  # (n + 1, 4, 4): frames[0] is the base, frames[i] = T_1 ... T_i
    end_effector: Array  # (4, 4): T_1 ... T_n Tran(e)

    @property
    def origins_m(self) -> Array:
        """(n + 1, 3) disc origins, base first."""
        return self.frames[:, :3, 3]

    @property
    def bending_rad(self) -> float:
        """Angle between the end faces of the base and the last disc (Sec. VI-A definition)."""
        z0 = self.frames[0, :3, 2]
        zn = self.frames[-1, :3, 2]
        return float(np.arccos(np.clip(z0 @ zn, -1.0, 1.0)))


def forward_kinematics_eq2(
    n_joints: int,
    spacing_m: float,
    phi_rad: float | Sequence[float] | Array = 0.0,
    theta_rad: float | Sequence[float] | Array = 0.0,
    psi_rad: float | Sequence[float] | Array = 0.0,
    end_offset_m: ArrayLike = (0.0, 0.0, 0.0),
) -> Pose:
    """Eq. 2: T_E = T_1 T_2 ... T_n Tran(e), with per-joint (or uniform) angles."""
    if n_joints < 1:
        raise ConfigError(f"the number of discs must be at least 1, got {n_joints}.")
    phis = _per_joint(phi_rad, n_joints, "phi")
    thetas = _per_joint(theta_rad, n_joints, "theta")
    psis = _per_joint(psi_rad, n_joints, "psi")
    frames = np.empty((n_joints + 1, 4, 4))
    frames[0] = np.eye(4)
    for i in range(n_joints):
        frames[i + 1] = frames[i] @ disc_transform_eq1(phis[i], thetas[i], psis[i], spacing_m)
    return Pose(frames=frames, end_effector=frames[-1] @ tran(end_offset_m))


# --- eq. 3: range of motion of one joint ---------------------------------------------------


def beta_eq3(radius_m: ArrayLike, gap_m: ArrayLike) -> Array:
    """Eq. 3: largest rotation between neighbouring discs, beta = pi - 2 arcsin(r / (r + d/2))."""
    r = np.asarray(radius_m, dtype=float)
    d = np.asarray(gap_m, dtype=float)
    if np.any(r <= 0) or np.any(d < 0):
        raise ConfigError("eq. 3 needs a positive disc radius and a non-negative gap.")
    return np.asarray(np.pi - 2.0 * np.arcsin(r / (r + d / 2.0)), dtype=float)


def gap_for_beta(beta_rad: float, radius_m: float) -> float:
    """Eq. 3 solved for d: d = 2 r (1 / cos(beta/2) - 1); the design rule behind r and d."""
    if not 0 < beta_rad < math.pi or radius_m <= 0:
        raise ConfigError("beta must lie in (0, 180) deg and the radius must be positive.")
    return 2.0 * radius_m * (1.0 / math.cos(beta_rad / 2.0) - 1.0)


def joint_tilt_rad(phi_rad: ArrayLike, theta_rad: ArrayLike) -> Array:
    """Tilt of a joint's z axis under Rot_x(phi) Rot_y(theta): cos(tilt) = cos(phi) cos(theta).

    The disc rims collide when the tilt reaches beta, whatever its direction (eq. 3 is
    axisymmetric), so combined flexion and lateral flexion share one budget.
    """
    c = np.cos(np.asarray(phi_rad, dtype=float)) * np.cos(np.asarray(theta_rad, dtype=float))
    return np.asarray(np.arccos(np.clip(c, -1.0, 1.0)), dtype=float)


@dataclass(frozen=True)
class RomRow:
    """One requirement of Sec. II-A against a design."""

    motion: str
    required_rad: float
    capacity_rad: float
    per_joint_rad: float  # needed per joint with the motion spread evenly over the joints
    limit_rad: float  # the per-joint limit that applies
    min_discs: int
    ok: bool
    note: str


def min_joints(required_rad: float, limit_rad: float) -> int:
    """Fewest joints that reach ``required`` at ``limit`` each (even spread)."""
    if required_rad <= 0:
        return 0
    return math.ceil(required_rad / limit_rad - 1e-12)


def rom_check(
    n_discs: int,
    beta_rad: float,
    requirements: RomRequirements | None = None,
    axial_limit_rad: float | None = None,
) -> list[RomRow]:
    """Check a design (n discs, beta per joint) against the Sec. II-A range of motion.

    Eq. 2 accumulates one rotation per disc, so the capacity is n x beta. Axial rotation (psi)
    is not bounded by the rim collision of eq. 3; the paper's claim treats it as if it were
    (``axial_limit_rad`` defaults to beta, flagged). The combined row spreads flexion and lateral
    flexion together over the joints and checks the resulting tilt against beta.
    """
    req = requirements or RomRequirements()
    if n_discs < 1 or not 0 < beta_rad < math.pi:
        raise ConfigError("the ROM check needs at least one disc and beta in (0, 180) deg.")
    axial = beta_rad if axial_limit_rad is None else axial_limit_rad
    rows: list[RomRow] = []
    for motion, required, limit, note in (
        ("flexion", req.flexion_rad, beta_rad, "sagittal, rim collision (eq. 3)"),
        ("lateral flexion", req.lateral_rad, beta_rad, "frontal, rim collision (eq. 3)"),
        (
            "rotation",
            req.rotation_rad,
            axial,
            "transverse: eq. 3 does not bound axial rotation; limit taken = "
            + ("beta (the paper's implicit reading)" if axial_limit_rad is None else "given"),
        ),
    ):
        rows.append(
            RomRow(
                motion=motion,
                required_rad=required,
                capacity_rad=n_discs * limit,
                per_joint_rad=required / n_discs,
                limit_rad=limit,
                min_discs=min_joints(required, limit),
                ok=n_discs * limit >= required - 1e-12,
                note=note,
            )
        )
    tilt = float(joint_tilt_rad(req.flexion_rad / n_discs, req.lateral_rad / n_discs))
    # fewest discs for the combined tilt: the tilt per joint falls as 1/n
    n_min = 1
    while float(joint_tilt_rad(req.flexion_rad / n_min, req.lateral_rad / n_min)) > beta_rad + 1e-12 and n_min < 10_000:
        n_min += 1
    rows.append(
        RomRow(
            motion="flexion + lateral",
            required_rad=float(joint_tilt_rad(req.flexion_rad, req.lateral_rad)),
            capacity_rad=n_discs * beta_rad,
            per_joint_rad=tilt,
            limit_rad=beta_rad,
            min_discs=n_min,
            ok=tilt <= beta_rad + 1e-12,
            note="both at once, tilt per joint against beta",
        )
    )
    return rows


# --- steerability: cable displacement against bending (Sec. VI-A, Fig. 10) -------------------


def cable_displacement_chord(
    bending_rad: ArrayLike, n_joints: int, cable_offset_m: float, hole_spacing_m: float = 0.0
) -> Array:
    """Rigid-joint chord model: cable retracted to bend n joints uniformly by a total angle.

    Per joint of angle p = bending / n, the cable between two holes at offset a from the axis
    and h apart along it, straddling the joint centre, shortens by h (1 - cos(p/2)) + 2 a
    sin(p/2) (a chord of the circle of radius a about the joint; h = 0 puts the holes at the
    joint plane, h = d adds under 0.1 mm at 100 deg). Linear in the bending to within 0.5 mm.
    """
    if n_joints < 1 or cable_offset_m <= 0 or hole_spacing_m < 0:
        raise ConfigError("the chord model needs n >= 1, a positive offset and h >= 0.")
    p = np.asarray(bending_rad, dtype=float) / n_joints
    per_joint = hole_spacing_m * (1.0 - np.cos(p / 2.0)) + 2.0 * cable_offset_m * np.sin(p / 2.0)
    return np.asarray(n_joints * per_joint, dtype=float)


def secant_moment_arm_m(cable_m: float, bending_rad: float) -> float:
    """Cable displacement per radian of bending: the effective (secant) moment arm."""
    if bending_rad <= 0:
        raise ConfigError("the secant moment arm needs a positive bending angle.")
    return cable_m / bending_rad


@dataclass(frozen=True)
class CalibratedSteerMap:
    """Polynomial through (0, 0) and the published points: c(b) = sum_k a_k b^k, k = 1..m.

    With the two published points (70 deg, 2.62 cm) and (100 deg, 5.23 cm) this is the quadratic
    through the origin; it is monotonic on [0, 100] deg. Outside the last point it extrapolates
    (``in_range`` says so).
    """

    coefficients: tuple[float, ...]  # a_1 .. a_m, cable_m = sum a_k bending_rad^k
    max_bending_rad: float

    @classmethod
    def fit(cls, calibration: SteerCalibration | None = None) -> CalibratedSteerMap:
        cal = calibration or SteerCalibration()
        b = np.asarray(cal.bending_rad)
        c = np.asarray(cal.cable_m)
        m = b.size
        vander = np.stack([b**k for k in range(1, m + 1)], axis=1)
        coef = np.linalg.solve(vander, c)
        grid = np.linspace(0.0, b[-1], 401)
        slope = sum(k * coef[k - 1] * grid ** (k - 1) for k in range(1, m + 1))
        if np.any(np.asarray(slope) < 0):
            raise ConfigError("the steer calibration points give a map that is not monotonic.")
        return cls(coefficients=tuple(float(x) for x in coef), max_bending_rad=float(b[-1]))

    def cable_m(self, bending_rad: ArrayLike) -> Array:
        b = np.asarray(bending_rad, dtype=float)
        out = np.zeros_like(b)
        for k, a in enumerate(self.coefficients, start=1):
            out = out + a * b**k
        return np.asarray(out, dtype=float)

    def bending_rad(self, cable_m: float) -> float:
        """Inverse map (bisection on the monotonic range, extended by 50 %)."""
        lo, hi = 0.0, 1.5 * self.max_bending_rad
        if cable_m <= 0:
            return 0.0
        if cable_m > float(self.cable_m(hi)):
            raise ConfigError(f"cable displacement {cable_m:g} m lies beyond the calibrated map's range.")
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if float(self.cable_m(mid)) < cable_m:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    def in_range(self, bending_rad: float) -> bool:
        return 0.0 <= bending_rad <= self.max_bending_rad + 1e-12


@dataclass(frozen=True)
class SteerRow:
    bending_rad: float
    chord_m: float
    calibrated_m: float
    paper_m: float | None
    extrapolated: bool


def steer_table(
    bending_rad: Sequence[float] | Array,
    design: DiscDesign | None = None,
    calibration: SteerCalibration | None = None,
) -> list[SteerRow]:
    """Both steerability models side by side, with the published point where there is one."""
    des = design or DiscDesign()
    cal = calibration or SteerCalibration()
    cmap = CalibratedSteerMap.fit(cal)
    b = np.asarray(bending_rad, dtype=float)
    chord = cable_displacement_chord(b, des.n_discs, des.cable_offset_m)
    calibrated = cmap.cable_m(b)
    paper = {round(math.degrees(x), 6): c for x, c in zip(cal.bending_rad, cal.cable_m, strict=True)}
    paper[0.0] = 0.0
    rows = []
    for bi, ch, ca in zip(b, chord, calibrated, strict=True):
        rows.append(
            SteerRow(
                bending_rad=float(bi),
                chord_m=float(ch),
                calibrated_m=float(ca),
                paper_m=paper.get(round(math.degrees(float(bi)), 6)),
                extrapolated=not cmap.in_range(float(bi)),
            )
        )
    return rows
