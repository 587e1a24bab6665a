"""Model results beside the paper's published values, for the ``exo reproduce`` report.

:func:`model_results` computes each value from the models and puts it beside the paper's value
read from ``data/paper_values_models.toml`` (each with its place in the paper), with a note that
says why they differ, which variant the toolkit uses, and where the paper is inconsistent.
"""

from __future__ import annotations

import math
import tomllib
from functools import lru_cache
from pathlib import Path
from typing import Any

from exo_cli.errors import ConfigError
from exo_cli.models.biomechanics import peak_compression_static, replay_paper_lift, spine_loads
from exo_cli.models.kinematics import (
    CalibratedSteerMap,
    beta_eq3,
    cable_displacement_chord,
    rom_check,
)
from exo_cli.models.kinetics import disc_forces_eq4_8
from exo_cli.models.params import (
    BodyParams,
    DiscDesign,
    Transmission,
    describe,
)
from exo_cli.resources import resource_path

PAPER_VALUES_PATH = resource_path("data", "paper_values_models.toml")


@lru_cache(maxsize=1)
def paper_values(path: Path = PAPER_VALUES_PATH) -> dict[str, dict[str, Any]]:
    """The paper's published model values, keyed by name (value, unit, source, description)."""
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: the paper's model values file is missing.") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML ({err}).") from None
    return {k: dict(v) for k, v in data.items() if isinstance(v, dict)}


def _row(name: str, computed: float, unit: str, key: str | None, note: str, **extra: Any) -> dict[str, Any]:
    pv = paper_values()
    paper = pv[key] if key else None
    return {
        "name": name,
        "computed": float(computed),
        "unit": unit,
        "paper": float(paper["value"]) if paper else None,
        "paper_source": str(paper["source"]) if paper else extra.pop("source", "not in the paper"),
        "note": note,
        **extra,
    }


def model_results() -> list[dict[str, Any]]:
    """Every model result the reproduce report shows, computed, beside the paper's value."""
    design = DiscDesign()
    body = BodyParams()  # D_e = 0.06 m, the best match to the paper (models.md)
    rows: list[dict[str, Any]] = []

    beta = float(beta_eq3(design.radius_m, design.gap_m))
    rows.append(
        _row(
            "range of motion per joint beta (r = 0.07 m, d = 0.00216 m)",
            math.degrees(beta),
            "deg",
            "beta_design",
            "Eq. 3 reproduces the design value.",
        )
    )
    rom = rom_check(design.n_discs, beta)
    worst = max(rom, key=lambda r: r.min_discs)
    flex = next(r for r in rom if r.motion == "flexion")
    rows.append(
        _row(
            "fewest discs meeting the Sec. II-A range of motion with beta = 20 deg",
            worst.min_discs,
            "1",
            "min_discs_claim",
            f"Eq. 2-3 alone need {flex.min_discs} discs for 70 deg flexion and {worst.min_discs} "
            f"for 90 deg rotation if axial rotation were limited to beta (eq. 3 does not bound "
            f"it: the ball joint's rims only collide in tilt); the paper's 'more than 6' is a "
            f"margin it does not derive. The prototype's 20 discs pass every requirement.",
        )
    )

    chord_100 = float(cable_displacement_chord(math.radians(100.0), design.n_discs, 0.030))
    chord_70 = float(cable_displacement_chord(math.radians(70.0), design.n_discs, 0.030))
    r_as_offset = float(cable_displacement_chord(math.radians(100.0), design.n_discs, design.radius_m))
    cmap = CalibratedSteerMap.fit()
    rows.append(
        _row(
            "cable displacement for 100 deg of bending (chord model, 20 discs, offset 30 mm)",
            100.0 * chord_100,
            "cm",
            "cable_at_100deg",
            f"The cable offset is not published; 30 mm is the secant arm of the paper's 5.23 cm "
            f"over 100 deg, so this agreement is by construction. r = 70 mm as the offset would "
            f"need {100 * r_as_offset:.1f} cm. The calibrated map passes through the point.",
        )
    )
    rows.append(
        _row(
            "cable displacement for 70 deg of bending (chord model)",
            100.0 * chord_70,
            "cm",
            "cable_at_70deg",
            f"The published points are not linear (secant arms 30 mm at 100 deg, 21 mm at "
            f"70 deg) and the rigid-joint chord model is, so the curvature is not geometric "
            f"(compliance or backlash measured through the Bowden cable is likely). The toolkit "
            f"shows both: the chord model and a quadratic calibrated map through the published "
            f"points ({100 * float(cmap.cable_m(math.radians(70.0))):.2f} cm here).",
        )
    )

    kin = disc_forces_eq4_8(design.n_discs, 200.0, design.cable_offset_m, design.backbone_arm_m)
    rows.append(
        _row(
            "backbone reaction on an inner disc for 200 N of cable (eq. 5-6)",
            kin.rows[1].backbone_n,
            "N",
            None,
            f"2 F_c r1/r2 with r1 = 30 mm and r2 = 15 mm (r2 not published; estimate 10-20 mm). "
            f"As published the balance ignores the bending angle, hole friction and the sheath "
            f"reaction, and eq. 7-8 set the base reaction to the full joint reaction "
            f"({kin.base.backbone_n:.0f} N; base moment {kin.base.moment_nm:.1f} Nm for 20 "
            f"discs, even). The text and the Fig. 3 caption disagree on which panel is even.",
            source="Sec. III-B, eq. 4-8 (no value published)",
        )
    )

    static_0 = spine_loads(math.radians(90.0), 0.0, body)
    static_250 = spine_loads(math.radians(90.0), 250.0, body)
    p0, p1 = float(static_0.compression_n), float(static_250.compression_n)
    rows.append(
        _row(
            "L5/S1 compression reduction at 90 deg flexion with 250 N (static eq. 9-11)",
            100.0 * (p0 - p1) / p0,
            "%",
            "assist_compression_claim",
            f"{p0:.0f} -> {p1:.0f} N with D_e = 0.06 m and horizontal levers (models.md). The "
            f"paper's 30 % (Sec. II-A) is tied to no stated posture or model, and its own "
            f"Sec. IV-B reports 37 % for the same 250 N.",
        )
    )

    rep = replay_paper_lift(body)
    comp, shear, erector = (rep.reductions[k] for k in ("compression", "shear", "erector"))
    bound, bound_angle = peak_compression_static(body)
    common = (
        "Quasi-static replay of eq. 9-11 (corrected: horizontal levers, alpha = theta, F_e "
        "clipped at 0), trunk 110 -> 0 deg over 4 s (raised cosine), 250 cos(pi t/8) N, "
        "D_e = 0.06 m. The paper's values come from a detailed dynamic musculoskeletal model "
        "(CoBi-Dyn), so a lumped static model is expected to differ by some percent."
    )
    rows.append(
        _row(
            "peak L5/S1 compression without assistance",
            comp.peak_without,
            "N",
            "compression_without",
            f"{common} No trajectory of this static model can exceed "
            f"sqrt((M/D_e)^2 + W^2) = {bound:.0f} N (at {math.degrees(bound_angle):.0f} deg); "
            f"this replay reaches it (design/models.md quotes 3429 N). Peak at "
            f"{comp.time_peak_without_s:.2f} s.",
        )
    )
    rows.append(
        _row(
            "peak L5/S1 compression with 250 N assistance",
            comp.peak_with,
            "N",
            "compression_with",
            f"Same replay; peak at {comp.time_peak_with_s:.2f} s (models.md quotes 2211 N).",
        )
    )
    rows.append(
        _row(
            "peak compression reduction, peak to peak",
            comp.peak_to_peak_pct,
            "%",
            "compression_reduction",
            "The paper's 'maximum' reductions compare peaks taken at different instants "
            f"({comp.time_peak_without_s:.2f} s vs {comp.time_peak_with_s:.2f} s here).",
        )
    )
    rows.append(
        _row(
            "compression reduction at the instant of the unassisted peak",
            comp.same_instant_pct,
            "%",
            None,
            "Reported apart from the peak-to-peak figure (models.md point 6); the paper gives "
            "only the peak-to-peak one.",
            source="not in the paper (Sec. IV-B compares peaks)",
        )
    )
    rows.append(
        _row(
            "peak L5/S1 shear without assistance",
            shear.peak_without,
            "N",
            "shear_without",
            f"{common} The shear peak is the weight above L5/S1 at 90 deg.",
        )
    )
    rows.append(
        _row(
            "peak L5/S1 shear with 250 N assistance",
            shear.peak_with,
            "N",
            "shear_with",
            f"Same replay; peak at {shear.time_peak_with_s:.2f} s (models.md: 339 N).",
        )
    )
    rows.append(
        _row(
            "peak shear reduction, peak to peak",
            shear.peak_to_peak_pct,
            "%",
            "shear_reduction",
            f"Peaks at different instants; at the instant of the unassisted peak the reduction "
            f"is {shear.same_instant_pct:.1f} %.",
        )
    )
    rows.append(
        _row(
            "peak lumped erector spinae force F_e (eq. 9), without -> with",
            erector.peak_without,
            "N",
            None,
            f"{erector.peak_without:.0f} -> {erector.peak_with:.0f} N "
            f"({erector.peak_to_peak_pct:.1f} % peak to peak). Not comparable with the paper's "
            f"33.5 -> 23.5 N: that is a mean per muscle fascicle of a detailed lumbar model "
            f"(about 76 fascicles), not the lumped F_e of eq. 9.",
            source="not comparable (Sec. IV-B gives a per-fascicle mean)",
        )
    )

    lever = Transmission.cable_lever(design.cable_offset_m, body.exo_arm_m)
    m_paper = 200.0 * Transmission().exo_force_per_tension * body.exo_arm_m
    m_lever = 200.0 * lever.exo_force_per_tension * body.exo_arm_m
    rows.append(
        _row(
            "L5/S1 moment of 200 N of cable tension (paper reading: cable force = force on back)",
            m_paper,
            "N m",
            None,
            f"Read literally, eq. 13 (F_r = T_r / r1) gives 200 N x 30 mm = {m_lever:.0f} N m, "
            f"while eq. 9 needs 60-90 N m from the exo at D_exo = 0.35 m. The toolkit keeps "
            f"cable tension, F_exo and the moment apart with an explicit ratio F_exo / T "
            f"(default 1, the paper's Sec. II-A/IV reading; 'cable-lever' = r1 / D_exo = "
            f"{lever.exo_force_per_tension:.3f}).",
            source="Sec. IV-A eq. 9 vs Sec. V-A eq. 13 (no value published)",
        )
    )
    return rows


def model_parameters() -> list[dict[str, Any]]:
    """The parameter sets the results above use, each row with its unit and source."""
    out: list[dict[str, Any]] = []
    for group, params in (("design", DiscDesign()), ("body", BodyParams())):
        for row in describe(params):
            out.append({"group": group, **row})
    return out
