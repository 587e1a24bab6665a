"""``exo analyze TABLE --sensitivity``: the Sobol' indices of a sweep table, as a table or JSON."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from exo_cli.errors import ExoError


def sensitivity_command(paths: list[Path], *, json_out: bool, echo: Any = print) -> None:
    """Print the indices of one Sobol' sweep table (:func:`exo_cli.analysis.sensitivity.sobol_indices`)."""
    import json

    from exo_cli.analysis.sensitivity import label, sobol_indices
    from exo_cli.sweep.results import read_sweep

    if len(paths) != 1 or paths[0].suffix != ".parquet":
        raise ExoError("--sensitivity takes one sweep table (.parquet) of a Sobol' sweep.", exit_code=2)
    if not paths[0].exists():
        raise ExoError(f"{paths[0]}: no such file.", exit_code=2)
    doc = sobol_indices(read_sweep(paths[0]))
    if json_out:
        echo(json.dumps(doc, indent=2, allow_nan=False))
        return
    echo(
        f"{doc['name']}: Sobol' indices of {len(doc['parameters'])} parameters, {doc['base_samples']} base samples "
        f"({doc['points']} points x {doc['runs_per_point']} runs), 95 % bootstrap CIs ({doc['resamples']} resamples)"
    )
    width = max(len(p) for p in doc["parameters"])
    for outcome, entry in doc["outcomes"].items():
        name, unit = label(outcome)
        echo("")
        echo(f"{name} ({outcome}): mean {entry['mean']:.4g} {unit}, SD {entry['variance'] ** 0.5:.3g} {unit}")
        if not entry["indices"]:
            echo(f"  {entry.get('note', '')}")
            continue
        echo(f"  {'parameter'.ljust(width)}  {'S1 (first order)':>24}  {'ST (total)':>24}")
        for r in entry["indices"]:
            s1 = f"{r['S1']:6.3f} [{r['S1_low']:6.3f}, {r['S1_high']:6.3f}]"
            st = f"{r['ST']:6.3f} [{r['ST_low']:6.3f}, {r['ST_high']:6.3f}]"
            echo(f"  {r['parameter'].ljust(width)}  {s1:>24}  {st:>24}")
