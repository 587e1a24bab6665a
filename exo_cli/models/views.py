"""What ``exo model`` shows: each model result as one JSON payload and as text tables.

Pure functions from model results to a :class:`ModelView`; the command line only parses
arguments, calls the model and renders the view (a rich table or one ``exo-model/1`` JSON
document). Angles are turned into degrees here, at the edge, and nowhere else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from exo_cli.models.kinetics import FLAGS


@dataclass
class TableView:
    """One table: a title, column headers and rows of already formatted cells."""

    title: str
    columns: list[str]
    rows: list[list[str]] = field(default_factory=list)


@dataclass
class ModelView:
    """A model result as the command line shows it: ``payload`` for ``--json``, ``tables`` and
    ``notes`` (printed after the last table) for the terminal."""

    command: str
    payload: dict[str, Any]
    tables: list[TableView]
    notes: list[str] = field(default_factory=list)

    def document(self) -> dict[str, Any]:
        """The ``exo-model/1`` JSON document (non-finite numbers as null)."""
        doc: dict[str, Any] = _finite({"schema": "exo-model/1", "command": self.command, **self.payload})
        return doc


def _finite(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


# --- rom ----------------------------------------------------------------------------------------


def rom_view(discs: int, beta_rad: float, source: str, rows: list[Any]) -> ModelView:
    """Range of motion of ``discs`` joints of ``beta_rad`` each (eq. 2-3) against the required
    motions (``exo_cli.models.kinematics.rom_check`` rows)."""
    payload = {
        "n_discs": discs,
        "beta_rad": beta_rad,
        "beta_source": source,
        "rows": [
            {
                "motion": r.motion,
                "required_rad": r.required_rad,
                "capacity_rad": r.capacity_rad,
                "per_joint_rad": r.per_joint_rad,
                "limit_rad": r.limit_rad,
                "min_discs": r.min_discs,
                "ok": r.ok,
                "note": r.note,
            }
            for r in rows
        ],
        "paper_claim": "Sec. III-A: easy to reach with more than 6 discs at beta = 20 deg",
    }
    table = TableView(
        f"Range of motion: n = {discs}, beta = {math.degrees(beta_rad):.2f} deg ({source})",
        ["motion", "required [deg]", "capacity [deg]", "per joint [deg]", "limit [deg]", "min discs", "ok"],
        [
            [
                r.motion,
                f"{math.degrees(r.required_rad):.1f}",
                f"{math.degrees(r.capacity_rad):.1f}",
                f"{math.degrees(r.per_joint_rad):.2f}",
                f"{math.degrees(r.limit_rad):.2f}",
                str(r.min_discs),
                "yes" if r.ok else "NO",
            ]
            for r in rows
        ],
    )
    notes = [
        "capacity = n x limit (eq. 2 accumulates one rotation per disc); angles in degrees.",
        "eq. 3 bounds tilt (rim collision), not axial rotation; rotation uses beta unless "
        "--axial-limit is given. The paper's 'more than 6 discs' is a margin it does not derive.",
    ]
    return ModelView("rom", payload, [table], notes)


# --- steer --------------------------------------------------------------------------------------


def steer_view(discs: int, offset_m: float, coefficients: list[float], rows: list[Any]) -> ModelView:
    """Cable displacement against bending: the chord model and the calibrated map (Fig. 10)."""
    payload = {
        "n_discs": discs,
        "cable_offset_m": offset_m,
        "calibration_coefficients": list(coefficients),
        "calibration_source": "Sec. VI-A (5.23 cm at 100 deg), Fig. 10 (2.62 cm at 70 deg)",
        "rows": [
            {
                "bending_rad": r.bending_rad,
                "chord_m": r.chord_m,
                "calibrated_m": r.calibrated_m,
                "paper_m": r.paper_m,
                "extrapolated": r.extrapolated,
            }
            for r in rows
        ],
    }
    table = TableView(
        f"Cable displacement vs bending: {discs} discs, chord offset {1000 * offset_m:g} mm",
        ["bending [deg]", "chord model [cm]", "calibrated [cm]", "paper [cm]"],
        [
            [
                f"{math.degrees(r.bending_rad):.0f}",
                f"{100 * r.chord_m:.2f}",
                f"{100 * r.calibrated_m:.2f}" + (" (extrap.)" if r.extrapolated else ""),
                "" if r.paper_m is None else f"{100 * r.paper_m:.2f}",
            ]
            for r in rows
        ],
    )
    notes = [
        "chord model: rigid joints, uniform bending, n x 2 a sin(bend / 2n); linear within 0.5 mm.",
        "calibrated: quadratic through (0, 0) and the paper's points; the paper's data are not "
        "linear, so the curvature is not geometric (compliance or backlash through the Bowden cable).",
    ]
    return ModelView("steer", payload, [table], notes)


# --- forces -------------------------------------------------------------------------------------


def _disc_equation(disc: int, discs: int) -> str:
    if disc == discs:
        return "eq. 4, 6 (distal)"
    if disc == 0:
        return "eq. 8 (base, even)" if discs % 2 == 0 else "eq. 7 (base, odd)"
    return "eq. 5, 6"


def forces_view(discs: int, cable_force_n: float, r1_m: float, r2_m: float, res: Any) -> ModelView:
    """Per-disc force balance, eq. 4-8 as published, with the flags that qualify it."""
    payload = {
        "n_discs": discs,
        "parity": res.parity,
        "cable_force_n": cable_force_n,
        "r1_m": r1_m,
        "r2_m": r2_m,
        "alpha_rad": res.alpha_rad,
        "rows": [
            {"disc": r.disc, "backbone_n": r.backbone_n, "joint_n": r.joint_n, "moment_nm": r.moment_nm}
            for r in res.rows
        ],
        "flags": {k: FLAGS[k] for k in res.flags},
    }
    table = TableView(
        f"Disc forces (eq. 4-8): n = {discs} ({res.parity}), F_c = {cable_force_n:g} N, "
        f"r1 = {1000 * r1_m:g} mm, r2 = {1000 * r2_m:g} mm, alpha = {math.degrees(res.alpha_rad):.1f} deg",
        ["disc", "backbone F_a [N]", "joint F_r [N]", "moment M [N m]", "equation"],
        [
            [
                "base" if r.disc == 0 else str(r.disc),
                f"{r.backbone_n:.1f}",
                f"{r.joint_n:.1f}",
                f"{r.moment_nm:.2f}" if r.disc == 0 else "",
                _disc_equation(r.disc, discs),
            ]
            for r in res.rows
        ],
    )
    return ModelView("forces", payload, [table], [f"[{k}] {FLAGS[k]}" for k in res.flags])


# --- spine --------------------------------------------------------------------------------------

SPINE_NOTES = (
    "erector F_e = lumped muscle force of eq. 9; never compare it with the paper's 33.5 N mean per-fascicle force.",
    "peak-to-peak compares maxima at different instants (the paper's reading); "
    "same-instant is the assisted value at the time of the unassisted peak.",
)


def _spine_notes(disc_angle_scale: float) -> list[str]:
    return [
        "eq. 9-11 corrected (models.md): horizontal levers = length x sin(trunk angle); disc "
        f"angle alpha = {disc_angle_scale:g} x trunk angle; F_exo projected on the disc axes; "
        "F_e clipped at 0.",
        *SPINE_NOTES,
    ]


def spine_prescribed_view(
    *,
    t_s: np.ndarray,
    theta_rad: np.ndarray,
    rep: Any,
    params: list[dict[str, Any]],
    body: Any,
    mass_kg: float,
    height_m: float,
    start_rad: float,
    duration_s: float,
    peak_force_n: float,
    disc_angle_scale: float,
) -> ModelView:
    """L5/S1 loads over the paper's prescribed lift (raised-cosine trunk, cosine assistance)."""
    start_deg = math.degrees(start_rad)
    payload = {
        "mode": "prescribed",
        "profile": {
            "trunk": f"raised cosine {start_deg:g} deg -> 0 over {duration_s:g} s",
            "assistance": f"{peak_force_n:g} cos(pi t / {2 * duration_s:g}) N",
        },
        "parameters": params,
        "reductions": {k: v.as_dict() for k, v in rep.reductions.items()},
        "clipped_samples": rep.clipped_samples,
    }
    table = TableView(
        f"L5/S1 loads, prescribed lift: trunk {start_deg:g} -> 0 deg in {duration_s:g} s, "
        f"{peak_force_n:g} cos(pi t/{2 * duration_s:g}) N; {mass_kg:g} kg, {height_m:g} m, "
        f"load {body.load_mass_kg:g} kg, D_e {body.erector_arm_m:g} m",
        ["quantity", "without [N @ s]", "with [N @ s]", "peak-to-peak [%]", "same instant [%]"],
        _reduction_rows(rep.reductions),
    )
    notes = _spine_notes(disc_angle_scale)
    if rep.clipped_samples:
        first = int(np.argmax(rep.with_.clipped))
        notes.append(
            f"F_e clipped at 0 in {rep.clipped_samples} of {t_s.size} samples, from "
            f"{t_s[first]:.2f} s (trunk {math.degrees(theta_rad[first]):.1f} deg): the assistance "
            "moment exceeds the gravity moment near upright."
        )
    return ModelView("spine", payload, [table], notes)


def _reduction_rows(reds: dict[str, Any]) -> list[list[str]]:
    rows = []
    for name in ("compression", "shear", "erector"):
        r = reds[name]
        rows.append(
            [
                "erector F_e" if name == "erector" else name,
                f"{r.peak_without:.0f} @ {r.time_peak_without_s:.2f}",
                f"{r.peak_with:.0f} @ {r.time_peak_with_s:.2f}",
                f"{r.peak_to_peak_pct:.1f}",
                f"{r.same_instant_pct:.1f}",
            ]
        )
    return rows


def _cycle_doc(c: Any) -> dict[str, Any]:
    return {
        "cycle": c.cycle,
        "n_samples": c.n_samples,
        "peak_tension_n": c.peak_tension_n,
        "peak_f_exo_n": c.peak_f_exo_n,
        "peak_exo_moment_nm": c.peak_exo_moment_nm,
        "mean_compression_without_n": c.mean_compression_without_n,
        "mean_compression_with_n": c.mean_compression_with_n,
        "mean_compression_pct": c.mean_compression_pct,
        "clipped_samples": c.clipped_samples,
        "reductions": {k: v.as_dict() for k, v in c.reductions.items()},
    }


def spine_trial_view(
    *,
    trial_path: str,
    status: Any,
    relief: Any,
    transmission: Any,
    params: list[dict[str, Any]],
    body: Any,
    mass_kg: float,
    height_m: float,
    disc_angle_scale: float,
) -> ModelView:
    """The predicted L5/S1 relief of a recorded trial, per cycle and pooled."""
    payload = {
        "mode": "trial",
        "trial": trial_path,
        "status": status,
        "transmission": {"exo_force_per_tension": transmission.exo_force_per_tension, "reading": transmission.reading},
        "parameters": params,
        "pooled": _cycle_doc(relief.pooled),
        "cycles": [_cycle_doc(c) for c in relief.cycles],
    }
    forces = TableView(
        f"Recorded assistance: {trial_path} ({len(relief.cycles)} cycles, status {status})",
        ["cycle", "peak tension T [N]", "peak F_exo [N]", "peak exo moment [N m]"],
    )
    loads = TableView(
        f"Predicted L5/S1 relief: load {body.load_mass_kg:g} kg, subject {mass_kg:g} kg, "
        f"{height_m:g} m, D_e {body.erector_arm_m:g} m",
        ["cycle", "F_p peak [N]", "p2p [%]", "same [%]", "mean [%]", "F_s peak [N]", "p2p [%]"],
    )
    for c in [*relief.cycles, relief.pooled]:
        comp, shear = c.reductions["compression"], c.reductions["shear"]
        label = "all" if c.cycle < 0 else str(c.cycle)
        forces.rows.append([label, f"{c.peak_tension_n:.0f}", f"{c.peak_f_exo_n:.0f}", f"{c.peak_exo_moment_nm:.1f}"])
        loads.rows.append(
            [
                label,
                f"{comp.peak_without:.0f} -> {comp.peak_with:.0f}",
                f"{comp.peak_to_peak_pct:.1f}",
                f"{comp.same_instant_pct:.1f}",
                f"{c.mean_compression_pct:.1f}",
                f"{shear.peak_without:.0f} -> {shear.peak_with:.0f}",
                f"{shear.peak_to_peak_pct:.1f}",
            ]
        )
    notes = [
        f"recorded 'force' is the cable tension T at the exo end (load cell); F_exo = "
        f"{transmission.exo_force_per_tension:.3g} x T ({transmission.reading} reading, models.md point 7); "
        "L5/S1 moment of the exo = F_exo x D_exo.",
        *_spine_notes(disc_angle_scale),
        "F_p compression, F_s shear, without -> with; p2p = peak to peak, same = at the "
        "instant of the unassisted peak, mean = of the cycle mean.",
    ]
    return ModelView("spine", payload, [forces, loads], notes)
