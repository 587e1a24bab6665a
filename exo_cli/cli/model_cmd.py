"""``exo model``: the paper's models on the command line (rom, steer, forces, spine).

Angles are in degrees at this edge only (said in each option's help); everything else is SI.
Each command prints a table, or one JSON document (``exo-model/1``) with ``--json``.
Heavy imports (numpy, rich, the models) stay inside the command functions.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from exo_cli.cli.common import user_errors

if TYPE_CHECKING:
    from rich.table import Table

model_app = typer.Typer(
    no_args_is_help=True,
    rich_markup_mode="rich",
    help="The paper's models: range of motion, steerability, disc forces, L5/S1 spine loads.",
)

JSON_HELP = "Print one JSON document (exo-model/1, SI units) instead of a table."


def register(app: typer.Typer) -> None:
    """Add ``exo model`` to the main app."""
    app.add_typer(
        model_app,
        name="model",
        help="The paper's models (eq. 1-11): range of motion, cable steering, disc forces, "
        "L5/S1 spine loads with and without assistance.",
    )


def _emit_json(command: str, payload: dict[str, Any]) -> None:
    import json
    import math

    def clean(x: Any) -> Any:
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [clean(v) for v in x]
        return x

    doc = clean({"schema": "exo-model/1", "command": command, **payload})
    typer.echo(json.dumps(doc, indent=2))


def _print(table: Table, notes: list[str]) -> None:
    from rich.console import Console
    from rich.markup import escape

    console = Console()
    console.print(table)
    for note in notes:
        console.print(f"[dim]- {escape(note)}[/dim]", highlight=False)


def _table(title: str, columns: list[str]) -> Table:
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=escape(title), title_justify="left")
    for i, col in enumerate(columns):
        table.add_column(escape(col), justify="left" if i == 0 else "right")
    return table


# --- rom ----------------------------------------------------------------------------------------


@model_app.command("rom")
@user_errors
def rom_command(
    discs: int = typer.Option(20, "--discs", "-n", help="Number of discs (joints) n."),
    beta_deg: float | None = typer.Option(
        None, "--beta", help="Range of motion per joint beta \\[deg]; default: eq. 3 of r and d."
    ),
    radius_m: float = typer.Option(0.07, "--radius", help="Disc radius r \\[m] (eq. 3)."),
    gap_m: float = typer.Option(0.00216, "--gap", help="Gap d between discs \\[m] (eq. 3)."),
    flexion_deg: float = typer.Option(70.0, "--flexion", help="Required flexion \\[deg]."),
    lateral_deg: float = typer.Option(20.0, "--lateral", help="Required lateral flexion \\[deg]."),
    rotation_deg: float = typer.Option(90.0, "--rotation", help="Required rotation \\[deg]."),
    axial_limit_deg: float | None = typer.Option(
        None,
        "--axial-limit",
        help="Axial rotation limit per joint \\[deg]; default beta (eq. 3 does not bound it).",
    ),
    as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
) -> None:
    """Check a design (n discs, beta) against the Sec. II-A range of motion (eq. 2-3)."""
    import math

    from exo_cli.models.kinematics import beta_eq3, rom_check
    from exo_cli.models.params import DiscDesign, RomRequirements

    DiscDesign(n_discs=discs, radius_m=radius_m, gap_m=gap_m)  # validates
    beta = math.radians(beta_deg) if beta_deg is not None else float(beta_eq3(radius_m, gap_m))
    req = RomRequirements(
        flexion_rad=math.radians(flexion_deg),
        lateral_rad=math.radians(lateral_deg),
        rotation_rad=math.radians(rotation_deg),
    )
    axial = None if axial_limit_deg is None else math.radians(axial_limit_deg)
    rows = rom_check(discs, beta, req, axial)
    source = "given" if beta_deg is not None else f"eq. 3, r = {radius_m:g} m, d = {gap_m:g} m"
    if as_json:
        _emit_json(
            "rom",
            {
                "n_discs": discs,
                "beta_rad": beta,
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
            },
        )
        return
    table = _table(
        f"Range of motion: n = {discs}, beta = {math.degrees(beta):.2f} deg ({source})",
        [
            "motion",
            "required [deg]",
            "capacity [deg]",
            "per joint [deg]",
            "limit [deg]",
            "min discs",
            "ok",
        ],
    )
    for r in rows:
        table.add_row(
            r.motion,
            f"{math.degrees(r.required_rad):.1f}",
            f"{math.degrees(r.capacity_rad):.1f}",
            f"{math.degrees(r.per_joint_rad):.2f}",
            f"{math.degrees(r.limit_rad):.2f}",
            str(r.min_discs),
            "yes" if r.ok else "NO",
        )
    _print(
        table,
        [
            "capacity = n x limit (eq. 2 accumulates one rotation per disc); angles in degrees.",
            "eq. 3 bounds tilt (rim collision), not axial rotation; rotation uses beta unless "
            "--axial-limit is given. The paper's 'more than 6 discs' is a margin it does not "
            "derive.",
        ],
    )


# --- steer --------------------------------------------------------------------------------------


@model_app.command("steer")
@user_errors
def steer_command(
    discs: int = typer.Option(20, "--discs", "-n", help="Number of discs (joints) n."),
    offset_m: float = typer.Option(0.030, "--offset", help="Cable offset from the backbone \\[m] (chord model)."),
    max_bend_deg: float = typer.Option(100.0, "--max-bend", help="Largest bending \\[deg]."),
    step_deg: float = typer.Option(10.0, "--step", help="Bending step \\[deg]."),
    as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
) -> None:
    """Cable displacement against bending: the chord model and the calibrated map (Fig. 10)."""
    import math

    import numpy as np

    from exo_cli.errors import ConfigError
    from exo_cli.models.kinematics import CalibratedSteerMap, steer_table
    from exo_cli.models.params import DiscDesign, SteerCalibration

    if not (0 < step_deg <= max_bend_deg <= 360):
        raise ConfigError("--step and --max-bend must satisfy 0 < step <= max-bend <= 360 deg.")
    design = DiscDesign(n_discs=discs, cable_offset_m=offset_m)
    cal = SteerCalibration()
    bends = np.arange(0.0, max_bend_deg + 1e-9, step_deg)
    marks = [math.degrees(b) for b in cal.bending_rad]
    bends = np.unique(np.concatenate([bends, [m for m in marks if m <= max_bend_deg]]))
    rows = steer_table(np.radians(bends), design, cal)
    cmap = CalibratedSteerMap.fit(cal)
    if as_json:
        _emit_json(
            "steer",
            {
                "n_discs": discs,
                "cable_offset_m": offset_m,
                "calibration_coefficients": list(cmap.coefficients),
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
            },
        )
        return
    table = _table(
        f"Cable displacement vs bending: {discs} discs, chord offset {1000 * offset_m:g} mm",
        ["bending [deg]", "chord model [cm]", "calibrated [cm]", "paper [cm]"],
    )
    for r in rows:
        table.add_row(
            f"{math.degrees(r.bending_rad):.0f}",
            f"{100 * r.chord_m:.2f}",
            f"{100 * r.calibrated_m:.2f}" + (" (extrap.)" if r.extrapolated else ""),
            "" if r.paper_m is None else f"{100 * r.paper_m:.2f}",
        )
    _print(
        table,
        [
            "chord model: rigid joints, uniform bending, n x 2 a sin(bend / 2n); linear within 0.5 mm.",
            "calibrated: quadratic through (0, 0) and the paper's points; the paper's data are "
            "not linear, so the curvature is not geometric (compliance or backlash through the "
            "Bowden cable).",
        ],
    )


# --- forces -------------------------------------------------------------------------------------


@model_app.command("forces")
@user_errors
def forces_command(
    discs: int = typer.Option(20, "--discs", "-n", help="Number of discs n (odd or even)."),
    cable_force_n: float = typer.Option(200.0, "--cable-force", help="Cable force F_c on the distal disc \\[N]."),
    r1_m: float = typer.Option(0.030, "--r1", help="Moment arm r1 of the cable \\[m]."),
    r2_m: float = typer.Option(0.015, "--r2", help="Moment arm r2 of the backbone reaction \\[m] (not published)."),
    as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
) -> None:
    """Per-disc force balance of the continuum mechanism, eq. 4-8 as published (flags shown)."""
    import math

    from exo_cli.models.kinetics import FLAGS, disc_forces_eq4_8

    res = disc_forces_eq4_8(discs, cable_force_n, r1_m, r2_m)
    if as_json:
        _emit_json(
            "forces",
            {
                "n_discs": discs,
                "parity": res.parity,
                "cable_force_n": cable_force_n,
                "r1_m": r1_m,
                "r2_m": r2_m,
                "alpha_rad": res.alpha_rad,
                "rows": [
                    {
                        "disc": r.disc,
                        "backbone_n": r.backbone_n,
                        "joint_n": r.joint_n,
                        "moment_nm": r.moment_nm,
                    }
                    for r in res.rows
                ],
                "flags": {k: FLAGS[k] for k in res.flags},
            },
        )
        return
    table = _table(
        f"Disc forces (eq. 4-8): n = {discs} ({res.parity}), F_c = {cable_force_n:g} N, "
        f"r1 = {1000 * r1_m:g} mm, r2 = {1000 * r2_m:g} mm, alpha = "
        f"{math.degrees(res.alpha_rad):.1f} deg",
        ["disc", "backbone F_a [N]", "joint F_r [N]", "moment M [N m]", "equation"],
    )
    for r in res.rows:
        if r.disc == discs:
            eq = "eq. 4, 6 (distal)"
        elif r.disc == 0:
            eq = "eq. 8 (base, even)" if discs % 2 == 0 else "eq. 7 (base, odd)"
        else:
            eq = "eq. 5, 6"
        table.add_row(
            "base" if r.disc == 0 else str(r.disc),
            f"{r.backbone_n:.1f}",
            f"{r.joint_n:.1f}",
            f"{r.moment_nm:.2f}" if r.disc == 0 else "",
            eq,
        )
    _print(table, [f"[{k}] {FLAGS[k]}" for k in res.flags])


# --- spine --------------------------------------------------------------------------------------


def _transmission(spec: str, r1_m: float, exo_arm_m: float) -> Any:
    from exo_cli.errors import ConfigError
    from exo_cli.models.params import Transmission

    if spec == "paper":
        return Transmission()
    if spec == "cable-lever":
        return Transmission.cable_lever(r1_m, exo_arm_m)
    try:
        ratio = float(spec)
    except ValueError:
        raise ConfigError(f"--transmission must be 'paper', 'cable-lever' or a number, got '{spec}'.") from None
    return Transmission(exo_force_per_tension=ratio, reading="given")


def _reduction_rows(table: Table, reds: dict[str, Any]) -> None:
    for name in ("compression", "shear", "erector"):
        r = reds[name]
        table.add_row(
            "erector F_e" if name == "erector" else name,
            f"{r.peak_without:.0f} @ {r.time_peak_without_s:.2f}",
            f"{r.peak_with:.0f} @ {r.time_peak_with_s:.2f}",
            f"{r.peak_to_peak_pct:.1f}",
            f"{r.same_instant_pct:.1f}",
        )


@model_app.command("spine")
@user_errors
def spine_command(
    trial: Annotated[
        Path | None,
        typer.Option(
            "--trial",
            help="Replay a recorded trial: its trunk angle and cable force (tension) instead of "
            "the paper's prescribed lift.",
        ),
    ] = None,
    mass_kg: float = typer.Option(78.0, "--mass", help="Subject body mass \\[kg]."),
    height_m: float = typer.Option(1.75, "--height", help="Subject height \\[m]."),
    load_kg: float | None = typer.Option(
        None, "--load", help="Load lifted \\[kg]; default 15, or the trial's load_kg."
    ),
    erector_arm_m: float = typer.Option(0.06, "--erector-arm", help="Erector spinae moment arm D_e \\[m] (0.05-0.06)."),
    exo_arm_m: float | None = typer.Option(
        None, "--exo-arm", help="Lever D_exo of the force on the back \\[m]; default 0.35 scaled."
    ),
    disc_angle_scale: float = typer.Option(
        1.0, "--disc-angle-scale", help="Disc angle alpha = k x trunk angle (default k = 1)."
    ),
    peak_force_n: float = typer.Option(
        250.0, "--peak-force", help="Prescribed assistance at full flexion \\[N] (no --trial)."
    ),
    start_deg: float = typer.Option(110.0, "--start", help="Trunk angle at the start of the prescribed lift \\[deg]."),
    duration_s: float = typer.Option(4.0, "--duration", help="Prescribed lift duration \\[s]."),
    transmission: str = typer.Option(
        "paper",
        "--transmission",
        help="Cable tension -> force on the back (--trial): 'paper' (F_exo = T), 'cable-lever' "
        "(F_exo = T r1 / D_exo) or a ratio F_exo / T.",
    ),
    r1_m: float = typer.Option(0.030, "--r1", help="Cable offset r1 \\[m] for 'cable-lever'."),
    as_json: bool = typer.Option(False, "--json", help=JSON_HELP),
) -> None:
    """L5/S1 compression, shear and erector force with and without assistance (eq. 9-11)."""
    import math

    import numpy as np

    from exo_cli.errors import ConfigError
    from exo_cli.models.biomechanics import (
        cosine_assistance_n,
        raised_cosine_trajectory,
        replay,
        replay_recorded,
    )
    from exo_cli.models.params import AssistProfile, BodyParams, describe

    if not 0.0 <= disc_angle_scale <= 2.0:
        raise ConfigError("--disc-angle-scale must lie in [0, 2].")
    trial_obj = None
    if trial is not None:
        from exo_cli.trial.reader import load_trial

        trial_obj = load_trial(trial)
        if load_kg is None and "load_kg" in trial_obj.attrs:
            load_kg = float(trial_obj.attrs["load_kg"])
    body = BodyParams.for_subject(
        mass_kg,
        height_m,
        load_mass_kg=15.0 if load_kg is None else load_kg,
        erector_arm_m=erector_arm_m,
        exo_arm_m=exo_arm_m,
    )
    params = describe(body)
    notes = [
        "eq. 9-11 corrected (models.md): horizontal levers = length x sin(trunk angle); disc "
        f"angle alpha = {disc_angle_scale:g} x trunk angle; F_exo projected on the disc axes; "
        "F_e clipped at 0.",
        "erector F_e = lumped muscle force of eq. 9; never compare it with the paper's 33.5 N mean per-fascicle force.",
        "peak-to-peak compares maxima at different instants (the paper's reading); "
        "same-instant is the assisted value at the time of the unassisted peak.",
    ]

    if trial_obj is None:
        profile = AssistProfile(
            peak_force_n=peak_force_n,
            duration_s=duration_s,
            start_angle_rad=math.radians(start_deg),
        )
        t = np.linspace(0.0, duration_s, 4001)
        theta = raised_cosine_trajectory(t, profile.start_angle_rad, duration_s)
        f_exo = cosine_assistance_n(t, peak_force_n, duration_s)
        rep = replay(t, theta, f_exo, body, disc_angle_scale * theta)
        if as_json:
            _emit_json(
                "spine",
                {
                    "mode": "prescribed",
                    "profile": {
                        "trunk": f"raised cosine {start_deg:g} deg -> 0 over {duration_s:g} s",
                        "assistance": f"{peak_force_n:g} cos(pi t / {2 * duration_s:g}) N",
                    },
                    "parameters": params,
                    "reductions": {k: v.as_dict() for k, v in rep.reductions.items()},
                    "clipped_samples": rep.clipped_samples,
                },
            )
            return
        table = _table(
            f"L5/S1 loads, prescribed lift: trunk {start_deg:g} -> 0 deg in {duration_s:g} s, "
            f"{peak_force_n:g} cos(pi t/{2 * duration_s:g}) N; {mass_kg:g} kg, {height_m:g} m, "
            f"load {body.load_mass_kg:g} kg, D_e {body.erector_arm_m:g} m",
            ["quantity", "without [N @ s]", "with [N @ s]", "peak-to-peak [%]", "same instant [%]"],
        )
        _reduction_rows(table, rep.reductions)
        if rep.clipped_samples:
            first = int(np.argmax(rep.with_.clipped))
            notes.append(
                f"F_e clipped at 0 in {rep.clipped_samples} of {t.size} samples, from "
                f"{t[first]:.2f} s (trunk {math.degrees(theta[first]):.1f} deg): the assistance "
                "moment exceeds the gravity moment near upright."
            )
        _print(table, notes)
        return

    sig = trial_obj.signals
    tr = _transmission(transmission, r1_m, body.exo_arm_m)
    theta_tr = np.asarray(sig["trunk_angle"], dtype=float)
    cycle = np.asarray(sig["cycle"])
    rel = replay_recorded(sig["time"], theta_tr, sig["force"], cycle, body, tr, disc_angle_scale)
    notes.insert(
        0,
        f"recorded 'force' is the cable tension T at the exo end (load cell); F_exo = "
        f"{tr.exo_force_per_tension:.3g} x T ({tr.reading} reading, models.md point 7); "
        "L5/S1 moment of the exo = F_exo x D_exo.",
    )
    if as_json:

        def cyc(c: Any) -> dict[str, Any]:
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

        _emit_json(
            "spine",
            {
                "mode": "trial",
                "trial": str(trial),
                "status": trial_obj.attrs.get("status"),
                "transmission": {
                    "exo_force_per_tension": tr.exo_force_per_tension,
                    "reading": tr.reading,
                },
                "parameters": params,
                "pooled": cyc(rel.pooled),
                "cycles": [cyc(c) for c in rel.cycles],
            },
        )
        return
    forces = _table(
        f"Recorded assistance: {trial} ({len(rel.cycles)} cycles, status {trial_obj.attrs.get('status')})",
        ["cycle", "peak tension T [N]", "peak F_exo [N]", "peak exo moment [N m]"],
    )
    relief = _table(
        f"Predicted L5/S1 relief: load {body.load_mass_kg:g} kg, subject {mass_kg:g} kg, "
        f"{height_m:g} m, D_e {body.erector_arm_m:g} m",
        ["cycle", "F_p peak [N]", "p2p [%]", "same [%]", "mean [%]", "F_s peak [N]", "p2p [%]"],
    )
    for c in [*rel.cycles, rel.pooled]:
        comp, shear = c.reductions["compression"], c.reductions["shear"]
        label = "all" if c.cycle < 0 else str(c.cycle)
        forces.add_row(
            label,
            f"{c.peak_tension_n:.0f}",
            f"{c.peak_f_exo_n:.0f}",
            f"{c.peak_exo_moment_nm:.1f}",
        )
        relief.add_row(
            label,
            f"{comp.peak_without:.0f} -> {comp.peak_with:.0f}",
            f"{comp.peak_to_peak_pct:.1f}",
            f"{comp.same_instant_pct:.1f}",
            f"{c.mean_compression_pct:.1f}",
            f"{shear.peak_without:.0f} -> {shear.peak_with:.0f}",
            f"{shear.peak_to_peak_pct:.1f}",
        )
    from rich.console import Console

    Console().print(forces)
    notes.append(
        "F_p compression, F_s shear, without -> with; p2p = peak to peak, same = at the "
        "instant of the unassisted peak, mean = of the cycle mean."
    )
    _print(relief, notes)
