"""``exo replay TRIAL.h5 --plant-params PLANT.toml --out DIR``: a recorded trial on the twin."""

from __future__ import annotations

from pathlib import Path

import typer

from exo_cli.cli.common import user_errors
from exo_cli.cli.twin_view import newtons, print_fit, print_stops


def replay(
    trial: Path = typer.Argument(..., help="A recorded exo-trial/1 file."),
    plant_params: Path = typer.Option(..., "--plant-params", help="The exo-plant/1 file (exo identify)."),
    out: Path = typer.Option(Path("replays"), "--out", "-o", help="Folder for the replayed trial file."),
    protocol: Path | None = typer.Option(
        None, "--protocol", help="Replay the same motion with this protocol's controller (gains, mode)."
    ),
    figures: bool = typer.Option(False, "--figures", help="Also draw the recorded-against-replayed figures."),
    force: bool = typer.Option(False, "--force", help="Replace an existing replay file."),
) -> None:
    """Simulate the recorded trial on the plant file (recorded trunk motion, the file's own
    protocol and controller), write it aligned sample for sample, and print the fit per signal
    beside the nominal plant's."""
    from exo_cli.twin.replay import replay_trial

    r = replay_trial(trial, plant_params, out, protocol_path=protocol, force=force)
    typer.echo(
        f"{r.path}: replay of {trial.name} on {plant_params.name}" + (f" ({r.stop_reason})" if r.stop_reason else "")
    )
    typer.echo(f"  wearer's motion: {r.motion}")
    print_fit(r.cycles, r.twin, r.nominal)
    print_stops({"nominal": r.nominal_stop_reason})
    typer.echo(
        f"  tracking RMSE: recorded {newtons(r.rmse_recorded_n)}, twin {newtons(r.rmse_twin_n)}, "
        f"nominal {newtons(r.rmse_nominal_n)}"
    )
    if figures:
        from exo_cli.figures.twin_figs import draw_replay_figures

        for p in draw_replay_figures(r, out, force=force):
            typer.echo(f"  figure: {p}")


def register(app: typer.Typer) -> None:
    app.command("replay")(user_errors(replay))
