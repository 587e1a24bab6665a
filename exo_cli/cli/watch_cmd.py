"""``exo watch``: a live scope of a running trial, from its LSL stream."""

from __future__ import annotations

from pathlib import Path

import typer

from exo_cli.cli.common import user_errors


def watch(
    stream: str | None = typer.Argument(
        None, help="The trial's stream: its name (exo-PROTOCOL-SUBJECT), source id, or part of it. Default: the newest."
    ),
    snapshot: Path | None = typer.Option(None, "--snapshot", help="Draw one frame into this PNG, without a window."),
    after: float = typer.Option(
        3.0, "--after", min=0.0, max=3600.0, help="With --snapshot: collect this long first (s)."
    ),
    window: float = typer.Option(10.0, "--window", min=1.0, max=120.0, help="Seconds of signal shown."),
    timeout: float = typer.Option(10.0, "--timeout", min=0.1, max=600.0, help="Wait this long for the stream (s)."),
    duration: float | None = typer.Option(
        None, "--duration", min=0.1, help="Close the live window after this long (s) and print its frame rate."
    ),
    fps: float = typer.Option(30.0, "--fps", min=0.0, max=1000.0, help="Frame-rate cap of the live window (0: none)."),
    force: bool = typer.Option(False, "--force", help="Overwrite the --snapshot PNG."),
) -> None:
    """Watch a running trial live: force and reference, trunk angle, motor current, cycle, events, RMSE."""
    from exo_cli.errors import ConfigError, ExoError, OutputExistsError
    from exo_cli.stream.lsl import unavailable_reason

    if snapshot is not None and snapshot.exists() and not force:
        raise OutputExistsError(f"{snapshot}: the file exists; use --force to overwrite it.")
    if snapshot is not None and snapshot.suffix.lower() != ".png":
        raise ConfigError(f"{snapshot}: --snapshot writes a PNG file (name it .png).")
    why = unavailable_reason()
    if why is not None:
        raise ExoError(f"exo watch reads LSL streams: {why}.")
    from exo_cli.stream import watch as w
    from exo_cli.stream.clock import import_pylsl

    pylsl = import_pylsl()
    info, notes = w.find_stream(pylsl, stream, timeout)
    for note in notes:
        typer.echo(note, err=True)
    typer.echo(f"watching {info.name()} ({info.source_id()})", err=True)
    if snapshot is not None:
        st = w.snapshot(pylsl, info, str(snapshot), after, window)
        typer.echo(f"wrote {snapshot} ({st.samples} samples received, {len(st.markers)} recent markers)")
        return
    frames, seconds, cpu_s = w.live(pylsl, info, window, duration, fps)
    if seconds > 0 and frames:
        typer.echo(
            f"{frames} frames in {seconds:.1f} s: {frames / seconds:.1f} frames per second "
            f"({1e3 * cpu_s / frames:.1f} ms of CPU per frame in this process)"
        )


def register(app: typer.Typer) -> None:
    app.command("watch")(user_errors(watch))
