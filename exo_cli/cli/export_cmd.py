"""``exo export TRIAL.h5 --format mat|csv|nwb --out PATH``: a trial file for MATLAB users (MAT),
spreadsheets and scripts (CSV, one file per group) or archives (NWB, ``pip install ".[nwb]"``).
Heavy imports stay inside the command."""

from __future__ import annotations

from pathlib import Path

import typer

from exo_cli.cli.common import user_errors


def export_command(
    trial: Path = typer.Argument(..., help="An exo-trial/1 file.", show_default=False),
    fmt: str = typer.Option(..., "--format", "-f", help="mat, csv or nwb.", metavar="mat|csv|nwb"),
    out: Path = typer.Option(
        ..., "--out", help="The file to write (mat, nwb) or the folder (csv: one file per group).", metavar="PATH"
    ),
    mat_version: str = typer.Option(
        "auto", "--mat-version", help="MAT: 5 (scipy, MATLAB; 2 GB per struct), 7.3 (HDF5), or auto (5 if it fits)."
    ),
    subject_age: str = typer.Option(
        "P18Y/", "--subject-age", help="NWB: the subject's age, ISO 8601 (P30Y; a range P18Y/P65Y; P18Y/: adult)."
    ),
    subject_sex: str = typer.Option("U", "--subject-sex", help="NWB: M, F, U (unknown) or O."),
    with_map: bool = typer.Option(
        False,
        "--with-map",
        help="Also write the import map that reads it back (CSV: in the folder; MAT: NAME.map.toml).",
    ),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing output."),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="Print nothing on success."),
) -> None:
    """Export a trial file to MAT, CSV or NWB.

    MAT: a struct per group with a units field; CSV: one file per group, a header of names and
    a row of units; NWB: TimeSeries with units, the subject code, the start time, the cycles as
    trials and the events. Exit status 2 for bad input; nothing is left half-written.
    """
    from exo_cli.io.exporter import export_trial

    path, what = export_trial(
        trial,
        fmt.lower(),
        out,
        force=force,
        mat_version=mat_version,
        subject_age=subject_age,
        subject_sex=subject_sex,
        with_map=with_map,
    )
    if not quiet:
        typer.echo(f"wrote {path} ({what})")


def register(app: typer.Typer) -> None:
    app.command("export")(user_errors(export_command))
