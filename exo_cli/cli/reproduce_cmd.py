"""``exo reproduce --out DIR``: simulate, analyse, draw and report the whole paper."""

from __future__ import annotations

from pathlib import Path

import typer

from exo_cli.cli.common import user_errors


def reproduce(
    out: Path = typer.Option(Path("reproduce"), "--out", "-o", help="Folder for the trials, figures and report."),
    seed: int = typer.Option(0, "--seed", min=0, help="Random seed of the simulated plant."),
    cycles: int | None = typer.Option(None, "--cycles", min=1, help="Fewer cycles for a quick look (the paper: 10)."),
    formats: str = typer.Option("png,pdf,svg", "--format", help="Figure formats, comma separated."),
    force: bool = typer.Option(False, "--force", help="Overwrite the files of an earlier run in OUT."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Print only where the results are."),
) -> None:
    """Simulate the paper's session closed and open loop, analyse it, draw every figure, and
    write report.md and report.json beside the paper's published values."""
    from exo_cli.reproduce import reproduce as run

    fmts = tuple(f.strip() for f in formats.split(",") if f.strip())
    run(
        out,
        seed=seed,
        cycles=cycles,
        formats=fmts,
        force=force,
        echo=typer.echo,
        progress=None if quiet else (lambda m: typer.echo(f"... {m}", err=True)),
    )


def register(app: typer.Typer) -> None:
    app.command("reproduce")(user_errors(reproduce))
