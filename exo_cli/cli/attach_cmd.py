"""``exo attach TRIAL.h5 RECORDING.xdf [--stream NAME]``: streams of a LabRecorder file copied
into the trial file's ``/streams`` (exo_cli.io.attach). Heavy imports stay inside the command."""

from __future__ import annotations

from pathlib import Path

import typer

from exo_cli.cli.common import user_errors


def attach_command(
    trial: Path = typer.Argument(..., help="An exo-trial/1 file, closed.", show_default=False),
    recording: Path = typer.Argument(
        ..., help="An XDF file (LabRecorder) holding the trial's markers.", show_default=False
    ),
    stream: list[str] = typer.Option(
        [], "--stream", help="The LSL name of a stream to attach (repeat for more); default: every numeric stream."
    ),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="Print nothing on success."),
) -> None:
    """Attach streams of an XDF recording (EMG, a force plate, ...) to a trial file.

    Aligned through the trial's LSL markers (in the recording) and its /clock table; /signals and
    everything else in the file stay as they were. A stream attached once is refused the second
    time. Exit status 2 for a recording that cannot be used; the trial file is then unchanged.
    """
    from exo_cli.io.attach import attach

    result = attach(trial, recording, stream)
    if quiet:
        return
    for a in result.attached:
        typer.echo(
            f"attached /streams/{a.group}: {a.samples} samples x {a.channels} channels"
            f" at {a.rate_hz:g} Hz, trial time {a.time_span[0]:.3f} to {a.time_span[1]:.3f} s"
        )
    for s in result.skipped:
        typer.echo(f"skipped {s}")
    typer.echo(f"aligned through {result.alignment}")


def register(app: typer.Typer) -> None:
    app.command("attach")(user_errors(attach_command))
