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
    from exo_cli.models.views import ModelView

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


def _show(view: ModelView, as_json: bool) -> None:
    """Render a model view: one JSON document, or rich tables followed by the notes."""
    if as_json:
        import json

        typer.echo(json.dumps(view.document(), indent=2))
        return
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = Console()
    for tv in view.tables:
        table = Table(title=escape(tv.title), title_justify="left")
        for i, col in enumerate(tv.columns):
            table.add_column(escape(col), justify="left" if i == 0 else "right")
        for row in tv.rows:
            table.add_row(*(escape(cell) for cell in row))
        console.print(table)
    for note in view.notes:
        console.print(f"[dim]- {escape(note)}[/dim]", highlight=False)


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
    from exo_cli.models.views import rom_view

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
    _show(rom_view(discs, beta, source, rows), as_json)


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
    from exo_cli.models.views import steer_view

    if not (0 < step_deg <= max_bend_deg <= 360):
        raise ConfigError("--step and --max-bend must satisfy 0 < step <= max-bend <= 360 deg.")
    design = DiscDesign(n_discs=discs, cable_offset_m=offset_m)
    cal = SteerCalibration()
    bends = np.arange(0.0, max_bend_deg + 1e-9, step_deg)
    marks = [math.degrees(b) for b in cal.bending_rad]
    bends = np.unique(np.concatenate([bends, [m for m in marks if m <= max_bend_deg]]))
    rows = steer_table(np.radians(bends), design, cal)
    cmap = CalibratedSteerMap.fit(cal)
    _show(steer_view(discs, offset_m, list(cmap.coefficients), rows), as_json)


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
    from exo_cli.models.kinetics import disc_forces_eq4_8
    from exo_cli.models.views import forces_view

    res = disc_forces_eq4_8(discs, cable_force_n, r1_m, r2_m)
    _show(forces_view(discs, cable_force_n, r1_m, r2_m, res), as_json)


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
    from exo_cli.models.views import spine_prescribed_view, spine_trial_view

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
        view = spine_prescribed_view(
            t_s=t,
            theta_rad=theta,
            rep=rep,
            params=params,
            body=body,
            mass_kg=mass_kg,
            height_m=height_m,
            start_rad=profile.start_angle_rad,
            duration_s=duration_s,
            peak_force_n=peak_force_n,
            disc_angle_scale=disc_angle_scale,
        )
        _show(view, as_json)
        return
    sig = trial_obj.signals
    tr = _transmission(transmission, r1_m, body.exo_arm_m)
    theta_tr = np.asarray(sig["trunk_angle"], dtype=float)
    rel = replay_recorded(sig["time"], theta_tr, sig["force"], np.asarray(sig["cycle"]), body, tr, disc_angle_scale)
    view = spine_trial_view(
        trial_path=str(trial),
        status=trial_obj.attrs.get("status"),
        relief=rel,
        transmission=tr,
        params=params,
        body=body,
        mass_kg=mass_kg,
        height_m=height_m,
        disc_angle_scale=disc_angle_scale,
    )
    _show(view, as_json)
