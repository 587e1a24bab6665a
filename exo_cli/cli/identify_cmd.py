"""``exo identify TRIAL.h5 [...] --out PLANT.toml``: a subject's digital twin from its trials."""

from __future__ import annotations

from pathlib import Path

import typer

from exo_cli.cli.common import user_errors
from exo_cli.cli.twin_view import print_fit, print_stops


def identify(
    trials: list[Path] = typer.Argument(..., help="One subject's exo-trial/1 files (closed or open loop)."),
    out: Path = typer.Option(..., "--out", "-o", help="The exo-plant/1 file to write."),
    force: bool = typer.Option(False, "--force", help="Replace --out if it exists."),
    refine: int = typer.Option(
        6, "--refine", min=0, max=50, help="Simulation least-squares steps (0: the direct regressions only)."
    ),
) -> None:
    """Estimate the plant from recorded trials alone (signals, tare, protocol; never /truth),
    fit on most cycles, check on the held-out ones, and write the plant file."""
    from exo_cli.errors import OutputExistsError
    from exo_cli.twin.identify import identify as run
    from exo_cli.twin.plantfile import write_plant_file

    if out.exists() and not force:
        raise OutputExistsError(f"{out}: exists; not overwritten (pass --force to replace it).")
    result = run(trials, refine_nfev=refine, progress=lambda m: typer.echo(f"  {m}", err=True))
    pf = result.plant_file
    write_plant_file(out, pf, overwrite=force)
    typer.echo(f"{out}: plant identified from {len(trials)} file(s), {result.evaluations} batched simulations")
    typer.echo("  lumped quantities (what the recordings tell), 95 % interval:")
    for name, v in pf.lumped.items():
        ci = f"[{v.ci95_low:.4g}, {v.ci95_high:.4g}]" if v.ci95_low is not None else "(no interval)"
        typer.echo(f"    {name:26s} {v.estimate:11.4g} {ci:26s} {v.unit}")
    typer.echo("  parameters with an interval:")
    for key, e in pf.identifiable().items():
        typer.echo(f"    {key:34s} {e.estimate:11.4g} [{e.ci95_low:.4g}, {e.ci95_high:.4g}]")
    if result.rejected:
        typer.echo("  not identified (95 % interval wider than a factor of 2, or outside design/plant.md's range):")
        for name, r in result.rejected.items():
            typer.echo(
                f"    {name:26s} rejected {r.estimate:.4g} [{r.ci[0]:.4g}, {r.ci[1]:.4g}]: {r.reason}; "
                f"{r.kept_from} {r.kept:.4g} kept"
            )
    if len(result.per_file_fit) == 1:
        print_fit(pf.fit.cycles, pf.fit.twin, pf.fit.nominal)
        print_stops(result.per_file_fit[0].stops)
        return
    for ff in result.per_file_fit:
        typer.echo(f"  {Path(ff.path).name}:")
        print_fit(ff.hold, ff.twin, ff.nominal)
        print_stops(ff.stops)
    typer.echo(f"  mean over the {len(result.per_file_fit)} files:")
    print_fit(None, pf.fit.twin, pf.fit.nominal)


def register(app: typer.Typer) -> None:
    app.command("identify")(user_errors(identify))
