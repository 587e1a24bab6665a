"""``exo inspect FILE``: a look inside one trial file (attributes, datasets, events)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from exo_cli.cli.common import user_errors


def inspect(
    file: Path = typer.Argument(..., help="An exo-trial/1 HDF5 file."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON document."),
) -> None:
    """Show a trial file's metadata, datasets with their units, tare and events."""
    import h5py

    from exo_cli.trial.reader import load_trial

    trial = load_trial(file)  # validates; one sentence if it is not a trial file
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
    typer.echo(f"  events: {len(trial.events)}")
    for e in trial.events:
        typer.echo(f"    t = {e.time_s:9.3f} s  tick {e.tick:7d}  {e.kind:14s} {e.message}")


def register(app: typer.Typer) -> None:
    app.command("inspect")(user_errors(inspect))
