"""``exo inspect FILE``: a look inside one trial file (attributes, datasets, events)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from exo_cli.cli.common import user_errors


def inspect(
    file: Path = typer.Argument(..., help="An exo-trial/1 HDF5 file."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON document."),
) -> None:
    """Show a trial file's metadata, datasets with their units, tare and events."""
    import h5py

    from exo_cli.trial.reader import load_trial
    from exo_cli.trial.streams import read_stream, stream_names

    trial = load_trial(file)  # validates; one sentence if it is not a trial file
    streams: dict[str, dict[str, Any]] = {n: _stream_doc(read_stream(file, n)) for n in stream_names(file)}
    with h5py.File(file, "r", locking=False) as f:
        datasets = {
            f"{g}/{k}": {
                "unit": str(f[g][k].attrs.get("unit", "")),
                "samples": int(f[g][k].shape[0]),
                "dtype": str(f[g][k].dtype),
            }
            for g in ("signals", "truth", "timing")
            if g in f
            for k in f[g]
        }
    attrs = {k: v for k, v in trial.attrs.items() if k not in ("protocol_toml", "config_json")}
    doc = {
        "path": str(file),
        "attrs": attrs,
        "datasets": datasets,
        "groups": trial.groups,
        "streams": streams,
        "events": [vars(e) for e in trial.events],
        "duration_s": float(trial.signals["time"][-1]) if trial.n_samples else 0.0,
    }
    if as_json:
        typer.echo(json.dumps(doc, indent=2, default=str))
        return
    typer.echo(f"{file}")
    for key in (
        "schema",
        "status",
        "abort_reason",
        "plant",
        "subject",
        "control_mode",
        "load_kg",
        "rate_hz",
        "seed",
        "created_utc",
        "software_version",
    ):
        if key in attrs:
            typer.echo(f"  {key:18s} {attrs[key]}")
    typer.echo(f"  {'samples':18s} {trial.n_samples} ({doc['duration_s']:.3f} s)")
    for name, group in trial.groups.items():
        typer.echo(f"  /{name}: " + ", ".join(f"{k} = {v}" for k, v in group.items() if k != "description"))
    typer.echo("  datasets:")
    for name, d in datasets.items():
        typer.echo(f"    /{name:28s} {d['unit']:8s} {d['dtype']:8s} {d['samples']}")
    for name, sd in streams.items():
        typer.echo(
            f"  /streams/{name}: {sd['type']} {sd['samples']} samples x {sd['channels']} channels at "
            f"{sd['nominal_rate_hz']:g} Hz, trial time {sd['time_s'][0]:.3f} to {sd['time_s'][1]:.3f} s, "
            f"{sd['gaps']} gaps, {sd['samples_expected']} expected"
        )
        typer.echo(f"    source {sd['source_id'] or '-'}; {sd['clock_offsets']} clock offsets")
        for lab, unit, where in zip(sd["channel_labels"], sd["channel_units"], sd["montage"], strict=True):
            typer.echo(f"    {lab:16s} {unit:6s} {where}")
    typer.echo(f"  events: {len(trial.events)}")
    for e in trial.events:
        typer.echo(f"    t = {e.time_s:9.3f} s  tick {e.tick:7d}  {e.kind:14s} {e.message}")


def _stream_doc(s: Any) -> dict[str, Any]:
    """What ``exo inspect`` says about one ``/streams/<name>`` group (exo_cli.trial.streams)."""
    m = s.meta
    montage = [
        " ".join(x for x in (m.muscles[i], m.sides[i], m.levels[i]) if x) if m.muscles else ""
        for i in range(m.channel_count)
    ]
    return {
        "type": m.type,
        "source_id": m.source_id,
        "nominal_rate_hz": m.nominal_rate_hz,
        "samples": s.samples,
        "channels": m.channel_count,
        "channel_labels": list(m.channel_labels),
        "channel_units": list(m.channel_units),
        "montage": montage,
        "time_s": [float(s.time[0]), float(s.time[-1])] if s.samples else [0.0, 0.0],
        "gaps": s.gaps,
        "samples_expected": s.samples_expected,
        "clock_offsets": int(s.clock_offsets.shape[0]),
    }


def register(app: typer.Typer) -> None:
    app.command("inspect")(user_errors(inspect))
