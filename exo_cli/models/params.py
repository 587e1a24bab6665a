"""Parameters of the paper's models: validated, frozen, each field with its unit and source.

Every number from the paper or the literature carries its source in the field's metadata
(``unit``, ``source``); :func:`describe` turns a parameter set into rows for tables and reports.
Tags in sources: [P] the paper (arXiv text in ``shared/paper``), [L] literature, [E] engineering
estimate, [D] derived here. Values are SI (m, kg, rad, N); degrees appear only at the edges.
Bad values raise :class:`~exo_cli.errors.ConfigError` with one sentence naming the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

from exo_cli.errors import ConfigError

G_M_S2 = 9.81  # standard gravity, rounded as in design/models.md golden values

#: NIOSH L5/S1 compression limits [L: NIOSH Work Practices Guide for Manual Lifting, 1981]
NIOSH_ACTION_LIMIT_N = 3400.0
NIOSH_MAX_PERMISSIBLE_N = 6400.0


def _p(value: Any, unit: str, source: str) -> Any:
    """A dataclass field with its unit and source in the metadata."""
    return field(default=value, metadata={"unit": unit, "source": source})


def _positive(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ConfigError(f"model parameter '{name}' must be a positive finite number, got {value!r}.")


def _within(obj: object, name: str, low: float, high: float, unit: str) -> None:
    value = getattr(obj, name)
    if not (isinstance(value, int | float) and math.isfinite(value) and low <= value <= high):
        raise ConfigError(f"model parameter '{name}' must lie in [{low:g}, {high:g}] {unit}, got {value!r}.")


def describe(params: object) -> list[dict[str, Any]]:
    """Rows ``{name, value, unit, source}`` for every field of a parameter dataclass."""
    rows = []
    for f in fields(params):  # type: ignore[arg-type]
        rows.append(
            {
                "name": f.name,
                "value": getattr(params, f.name),
                "unit": f.metadata.get("unit", ""),
                "source": f.metadata.get("source", ""),
            }
        )
    return rows


@dataclass(frozen=True)
class DiscDesign:
    """Geometry of the continuum mechanism (Sec. II-B, III-A, III-B)."""

    n_discs: int = _p(20, "1", "[P] Sec. II-B: twenty segments, each a disc on a ball joint")
    radius_m: float = _p(0.07, "m", "[P] Sec. III-A: r = 0.07 m chosen for beta = 20 deg")
    gap_m: float = _p(0.00216, "m", "[P] Sec. III-A: d = 0.00216 m chosen for beta = 20 deg")
    joint_spacing_m: float = _p(0.0235, "m", "[E] models.md: l not published, estimate 22-25 mm (midpoint)")
    cable_offset_m: float = _p(
        0.030,
        "m",
        "[D] secant moment arm of Sec. VI-A: 5.23 cm of cable for 100 deg (models.md); "
        "the cable offset itself is not published",
    )
    backbone_arm_m: float = _p(0.015, "m", "[E] models.md: r2 not published, estimate 10-20 mm (midpoint)")

    def __post_init__(self) -> None:
        if not (isinstance(self.n_discs, int) and 1 <= self.n_discs <= 500):
            raise ConfigError(f"model parameter 'n_discs' must be an integer in [1, 500], got {self.n_discs!r}.")
        _positive(self, "radius_m", "joint_spacing_m", "cable_offset_m", "backbone_arm_m")
        _within(self, "gap_m", 0.0, 1.0, "m")
        _within(self, "radius_m", 0.0, 1.0, "m")


@dataclass(frozen=True)
class RomRequirements:
    """What the wearer must be free to do (Sec. II-A)."""

    flexion_rad: float = _p(math.radians(70.0), "rad", "[P] Sec. II-A: 70 deg lumbar flexion in stoop lifting")
    lateral_rad: float = _p(math.radians(20.0), "rad", "[P] Sec. II-A: 20 deg lateral flexion (frontal plane)")
    rotation_rad: float = _p(math.radians(90.0), "rad", "[P] Sec. II-A: 90 deg rotation (transverse plane)")

    def __post_init__(self) -> None:
        for name in ("flexion_rad", "lateral_rad", "rotation_rad"):
            _within(self, name, 0.0, 2 * math.pi, "rad")


@dataclass(frozen=True)
class SteerCalibration:
    """Published (bending, cable displacement) points of the steerability test.

    [P] Sec. VI-A and Fig. 10 of the text (Fig. 11 in the published numbering): 5.23 cm of cable
    for 100 deg of bending, 2.62 cm shown at 70 deg, 0 at 0 (models.md).
    """

    bending_rad: tuple[float, ...] = _p(
        (math.radians(70.0), math.radians(100.0)),
        "rad",
        "[P] Sec. VI-A (100 deg) and Fig. 10 of the text (70 deg point)",
    )
    cable_m: tuple[float, ...] = _p((0.0262, 0.0523), "m", "[P] Sec. VI-A: 5.23 cm; Fig. 10 of the text: 2.62 cm")

    def __post_init__(self) -> None:
        if len(self.bending_rad) != len(self.cable_m) or not self.bending_rad:
            raise ConfigError("steer calibration needs as many cable displacements as bending angles.")
        prev_b, prev_c = 0.0, 0.0
        for b, c in zip(self.bending_rad, self.cable_m, strict=True):
            if not (math.isfinite(b) and math.isfinite(c) and b > prev_b and c > prev_c):
                raise ConfigError(
                    "steer calibration points must increase strictly in both bending and "
                    "cable displacement, starting above (0, 0)."
                )
            prev_b, prev_c = b, c


@dataclass(frozen=True)
class BodyParams:
    """Static sagittal model at L5/S1 (eq. 9-11) for one subject and load.

    Defaults: 50th-percentile male, 78 kg, 1.75 m (models.md parameter set).
    """

    body_mass_kg: float = _p(78.0, "kg", "[L] 50th-percentile male (models.md)")
    height_m: float = _p(1.75, "m", "[L] 50th-percentile male (models.md)")
    upper_mass_fraction: float = _p(
        0.54,
        "1",
        "[L] mass above L5/S1 incl. arms: Dempster / Winter segment tables; de Leva 1996",
    )
    com_distance_m: float = _p(
        0.331,
        "m",
        "[L] centre of mass above L5/S1 along the trunk, arms hanging included (Winter; de Leva 1996; models.md)",
    )
    load_mass_kg: float = _p(15.0, "kg", "[P] Sec. II-A, VI: 15 kg lifted")
    load_distance_m: float = _p(
        0.45,
        "m",
        "[L] load 0.45 m horizontal from L5/S1 at 90 deg flexion (Chaffin, Occupational Biomechanics; models.md)",
    )
    erector_arm_m: float = _p(
        0.06,
        "m",
        "[L] erector spinae moment arm: 0.06 m from imaging studies, best match to the paper "
        "(0.05 m in fixed-arm models; models.md)",
    )
    exo_arm_m: float = _p(0.35, "m", "[E] models.md: D_exo, lever of the force on the back about L5/S1")
    gravity_m_s2: float = _p(G_M_S2, "m/s^2", "standard gravity (models.md: g = 9.81)")

    def __post_init__(self) -> None:
        _within(self, "body_mass_kg", 20.0, 250.0, "kg")
        _within(self, "height_m", 1.0, 2.4, "m")
        _within(self, "upper_mass_fraction", 0.05, 0.95, "")
        _within(self, "load_mass_kg", 0.0, 100.0, "kg")
        _positive(self, "com_distance_m", "load_distance_m", "erector_arm_m", "exo_arm_m")
        _within(self, "com_distance_m", 0.0, 2.0, "m")
        _within(self, "load_distance_m", 0.0, 2.0, "m")
        _within(self, "erector_arm_m", 0.0, 0.5, "m")
        _within(self, "exo_arm_m", 0.0, 2.0, "m")
        _within(self, "gravity_m_s2", 1.0, 30.0, "m/s^2")

    @property
    def upper_mass_kg(self) -> float:
        """m_body of eq. 9-11: the mass above L5/S1."""
        return self.upper_mass_fraction * self.body_mass_kg

    @classmethod
    def for_subject(
        cls,
        body_mass_kg: float = 78.0,
        height_m: float = 1.75,
        *,
        load_mass_kg: float = 15.0,
        erector_arm_m: float | None = None,
        exo_arm_m: float | None = None,
    ) -> BodyParams:
        """The default set scaled to a subject: masses with body mass, lengths with height.

        Geometric similarity, as segment tables give lengths as fractions of stature
        [L: Winter; de Leva 1996]. The mass fraction stays 0.54; the load and exo levers and the
        erector arm scale with height unless given (the exo's shoulder brace moves with the
        trunk).
        """
        ref = cls()
        k = height_m / ref.height_m
        return cls(
            body_mass_kg=body_mass_kg,
            height_m=height_m,
            com_distance_m=ref.com_distance_m * k,
            load_mass_kg=load_mass_kg,
            load_distance_m=ref.load_distance_m * k,
            erector_arm_m=ref.erector_arm_m * k if erector_arm_m is None else erector_arm_m,
            exo_arm_m=ref.exo_arm_m * k if exo_arm_m is None else exo_arm_m,
        )

    def with_(self, **changes: Any) -> BodyParams:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)


#: Named readings of the transmission from cable tension to the force on the back (models.md
#: point 7). ``paper``: the paper's Sec. II-A/IV and eq. 14 treat the cable force as the force
#: perpendicular to the back (ratio 1), which is also how the simulated plant couples the cable to
#: the back through the braces. ``cable-lever``: the cable only makes a moment T r1 about the
#: backbone (eq. 13 read literally), delivered as a couple, equivalent to T r1 / D_exo at the
#: shoulder brace.
TRANSMISSION_READINGS = ("paper", "cable-lever")


@dataclass(frozen=True)
class Transmission:
    """Cable tension -> force on the back: F_exo = ratio x T (models.md point 7)."""

    exo_force_per_tension: float = _p(
        1.0,
        "1",
        "[P] reading of Sec. II-A / IV and eq. 14: the cable force is the force on the back",
    )
    reading: str = _p("paper", "", "models.md point 7")

    def __post_init__(self) -> None:
        _within(self, "exo_force_per_tension", 0.0, 10.0, "")

    @classmethod
    def cable_lever(cls, cable_offset_m: float, exo_arm_m: float) -> Transmission:
        """The literal eq. 13 reading: the cable's moment T r1 as a couple, T r1 / D_exo."""
        if cable_offset_m <= 0 or exo_arm_m <= 0:
            raise ConfigError("the cable offset and D_exo must be positive for 'cable-lever'.")
        return cls(exo_force_per_tension=cable_offset_m / exo_arm_m, reading="cable-lever")


@dataclass(frozen=True)
class AssistProfile:
    """The paper's prescribed assistance and trunk motion for the simulated lift (Sec. IV-B)."""

    peak_force_n: float = _p(250.0, "N", "[P] Sec. IV-B: 250 N at full flexion, cosine to 0 at 4 s")
    duration_s: float = _p(4.0, "s", "[P] Sec. IV-B: 0 to 4 s, from full flexion to erect")
    start_angle_rad: float = _p(math.radians(110.0), "rad", "[E] models.md: trunk from 110 deg to 0 over 4 s")

    def __post_init__(self) -> None:
        _within(self, "peak_force_n", 0.0, 2000.0, "N")
        _positive(self, "duration_s")
        _within(self, "start_angle_rad", 0.0, math.pi, "rad")
