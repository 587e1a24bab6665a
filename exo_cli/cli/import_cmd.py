"""``exo import SOURCE --map MAP.toml --out TRIAL.h5``: a MAT (v5, v7.3) or CSV recording as an
``exo-trial/1`` file (exo_cli.io.importer). Heavy imports stay inside the command."""

from __future__ import annotations

from pathlib import Path

import typer

from exo_cli.cli.common import user_errors


def import_command(
    source: Path = typer.Argument(..., help="The recording: a .mat (v5 or v7.3) or .csv file.", show_default=False),
    map_path: Path = typer.Option(
        ..., "--map", help="The import map (TOML): columns, units, time base, attributes, cycles.", metavar="MAP.toml"
    ),
    out: Path = typer.Option(..., "--out", help="The trial file to write.", metavar="TRIAL.h5"),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing output file."),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="Print nothing on success."),
) -> None:
    """Import a MATLAB/Simulink (MAT) or DAQ (CSV) recording as a trial file.

    The map gives the columns and their units (converted to SI), the time base (resampled when
    the time stamps jitter), the subject code, load and mode, and how to find the cycles from
    the trunk angle when the source has none. The file records the source's name and sha256 and
    the map. Exit status 2 for bad input; nothing is written then.
    """
    from exo_cli.io.importer import import_recording

    res = import_recording(source, map_path, out, force=force)
    if quiet:
        return
    extra = ""
    if res.derived:
        extra += f"; estimated {', '.join(res.derived)}"
    if res.missing:
        extra += f"; not in the source (NaN): {', '.join(res.missing)}"
    typer.echo(
        f"wrote {res.path}: {res.samples} samples at {res.rate_hz:g} Hz, {res.cycles} cycles "
        f"({'resampled' if res.resampled else 'time stamps kept'}){extra}"
    )


def register(app: typer.Typer) -> None:
    app.command("import")(user_errors(import_command))
