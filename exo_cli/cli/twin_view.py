"""The fit tables ``exo identify`` and ``exo replay`` print (design/digital-twin.md, "Fit")."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import typer


def print_fit(cycles: Sequence[int] | None, twin: Mapping[str, float], nominal: Mapping[str, float]) -> None:
    """The fit % per signal with the twin and the nominal plant (``cycles`` None: each file's own)."""
    which = "each file's held-out cycles" if cycles is None else f"the held-out cycles {list(cycles)}"
    typer.echo(f"  fit % on {which} (100 = perfect, 0 = the mean):")
    typer.echo(f"    {'signal':18s} {'twin':>8s} {'nominal':>8s}")
    for k in twin:
        typer.echo(f"    {k:18s} {twin[k]:8.1f} {nominal.get(k, float('nan')):8.1f}")


def print_stops(stops: Mapping[str, str]) -> None:
    """One line for each replay the supervisor stopped (its fit is of the rows before the stop)."""
    for plant, reason in stops.items():
        if reason:
            typer.echo(f"    the {plant} plant's replay was stopped by the supervisor: {reason}")


def newtons(x: float) -> str:
    return "stopped" if math.isnan(x) else f"{x:.2f} N"
