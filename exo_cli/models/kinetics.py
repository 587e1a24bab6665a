"""Kinetics of the continuum mechanism: the disc force balance of eq. 4-8, as published.

The cable pulls the distal disc with F_c; r1 and r2 are the moment arms of the cable and of the
backbone reaction about the spherical joint. The paper gives neither r2 nor l (models.md:
estimates r2 10-20 mm, l 22-25 mm). The published balance is implemented as printed; where it
is questionable the result carries a flag (:data:`FLAGS`), and the table says which apply.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from exo_cli.errors import ConfigError

#: Where the published balance is questionable (models.md, Kinetics; paper Sec. III-B, Fig. 3).
FLAGS: dict[str, str] = {
    "bending-ignored": (
        "eq. 4-6 give the same forces at every bending angle: the three-force balance is drawn "
        "for one configuration and the reaction directions do not turn with the discs"
    ),
    "hole-friction-ignored": (
        "friction of the cable in the disc holes is ignored, so F_c at the distal disc is taken "
        "equal to the load-cell tension at the base"
    ),
    "sheath-reaction-ignored": (
        "the Bowden sheath pushes on the base with the cable tension; eq. 7-8 leave it out of the base balance"
    ),
    "base-reaction-magnitude": (
        "eq. 7-8 set the backbone reaction at the base to the full joint-reaction magnitude "
        "F_r1, although F_r1 is inclined at alpha to the backbone"
    ),
    "even-moment": (
        "for an even number of discs the base also needs M = 2 F_a0 r2 (eq. 8); the paper "
        "does not say why parity matters"
    ),
    "fig3-caption": (
        "the text says Fig. 3(a) is the even case and (b) the odd one; the caption says the "
        "opposite; the toolkit follows eq. 7 (odd: force only) and eq. 8 (even: force + moment)"
    ),
    "r2-not-published": ("r2 (and l) are not given in the paper; the values used are estimates (models.md)"),
}


def kinetic_angle_eq4(r1_m: float, r2_m: float) -> float:
    """Eq. 4: alpha = arctan(r1 / r2), the inclination of the joint reaction."""
    _check_arms(r1_m, r2_m)
    return math.atan2(r1_m, r2_m)


def _check_arms(r1_m: float, r2_m: float) -> None:
    if not (r1_m > 0 and r2_m > 0 and math.isfinite(r1_m) and math.isfinite(r2_m)):
        raise ConfigError("the moment arms r1 and r2 must be positive (eq. 4).")


def distal_disc_forces_eq4(cable_force_n: float, r1_m: float, r2_m: float) -> tuple[float, float]:
    """Eq. 4: distal disc n, backbone F_an = F_c tan(alpha), joint F_rn = F_c sec(alpha)."""
    alpha = kinetic_angle_eq4(r1_m, r2_m)
    return cable_force_n * math.tan(alpha), cable_force_n / math.cos(alpha)


def inner_disc_forces_eq5(joint_force_n: float, r1_m: float, r2_m: float) -> tuple[float, float]:
    """Eq. 5: disc n-1 and below, F_r(i-1) = F_r(i), F_a(i) = 2 F_r(i) sin(alpha)."""
    alpha = kinetic_angle_eq4(r1_m, r2_m)
    return 2.0 * joint_force_n * math.sin(alpha), joint_force_n


@dataclass(frozen=True)
class DiscForceRow:
    """Forces on one disc (index 1 .. n from the base up; 0 is the base)."""

    disc: int
    backbone_n: float  # F_a: reaction of the backbone on the disc
    joint_n: float  # F_r: reaction of the disc below on this disc (F_a0's partner at the base)
    moment_nm: float = 0.0  # base only, even number of discs (eq. 8)


@dataclass(frozen=True)
class DiscForceTable:
    """Eq. 4-8 for one design and cable force."""

    n_discs: int
    cable_force_n: float
    r1_m: float
    r2_m: float
    alpha_rad: float
    rows: list[DiscForceRow]  # distal disc first, base last
    flags: list[str] = field(default_factory=list)

    @property
    def base(self) -> DiscForceRow:
        return self.rows[-1]

    @property
    def parity(self) -> str:
        return "even" if self.n_discs % 2 == 0 else "odd"


def disc_forces_eq4_8(n_discs: int, cable_force_n: float, r1_m: float, r2_m: float) -> DiscForceTable:
    """Eq. 4-8: per-disc backbone and joint reactions, and the base reaction (and moment).

    Distal disc: F_an = F_c r1/r2, F_rn = F_c sqrt(r1^2 + r2^2)/r2 (eq. 4, 6). Other discs:
    F_a = 2 F_c r1/r2, same F_r (eq. 5, 6). Base: F_a0 = F_r1 (eq. 7, odd), plus
    M = 2 F_a0 r2 for an even number of discs (eq. 8).
    """
    if not (isinstance(n_discs, int) and n_discs >= 1):
        raise ConfigError(f"the number of discs must be a positive integer, got {n_discs!r}.")
    if not (cable_force_n >= 0 and math.isfinite(cable_force_n)):
        raise ConfigError(f"the cable force must be zero or positive (a cable cannot push), got {cable_force_n!r}.")
    alpha = kinetic_angle_eq4(r1_m, r2_m)
    f_an, f_rn = distal_disc_forces_eq4(cable_force_n, r1_m, r2_m)
    rows = [DiscForceRow(disc=n_discs, backbone_n=f_an, joint_n=f_rn)]
    f_r = f_rn
    for disc in range(n_discs - 1, 0, -1):
        f_a, f_r = inner_disc_forces_eq5(f_r, r1_m, r2_m)
        rows.append(DiscForceRow(disc=disc, backbone_n=f_a, joint_n=f_r))
    f_a0 = f_r  # eq. 7 / 8: F_a0 = F'_r1 = F_r1
    moment = 2.0 * f_a0 * r2_m if n_discs % 2 == 0 else 0.0
    rows.append(DiscForceRow(disc=0, backbone_n=f_a0, joint_n=f_r, moment_nm=moment))
    flags = [
        "bending-ignored",
        "hole-friction-ignored",
        "sheath-reaction-ignored",
        "base-reaction-magnitude",
        "r2-not-published",
        "fig3-caption",
    ]
    if n_discs % 2 == 0:
        flags.append("even-moment")
    return DiscForceTable(
        n_discs=n_discs,
        cable_force_n=cable_force_n,
        r1_m=r1_m,
        r2_m=r2_m,
        alpha_rad=alpha,
        rows=rows,
        flags=flags,
    )
