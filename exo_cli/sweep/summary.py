"""Which swept parameters move the tracking error (and the hysteresis loop) most.

The measure, over the runs that completed (a safety-stopped run's metrics cover only its
cycles before the stop, so they would bias the means; they are counted apart):

- **effect size**: the range (max - min) of the mean of the metric across the parameter's
  levels (a grid parameter: each of its values; a random parameter: ``bins`` bins holding
  equal numbers of runs, i.e. quantile bins), in the metric's unit. Parameters are ranked by
  it. Every other parameter, the subjects and the seeds are pooled within a level, so on a full
  grid (or random sampling) this is the parameter's main effect.
- **Spearman's rho**: the rank correlation between the parameter's value and the metric over
  the same runs (monotone trend and its sign; ``None`` for a parameter that is not a number).

The subjects are reported as a factor too when the sweep has more than one. The same numbers
feed the figures (:mod:`exo_cli.figures.sweep_figs`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from exo_cli.errors import ExoError

if TYPE_CHECKING:
    import pandas as pd

    from exo_cli.sweep.results import SweepTable

SUMMARY_SCHEMA = "exo-sweep-summary/1"
#: the metrics summarised when the table has them: the RMS tracking error, the loop width
TARGETS: tuple[tuple[str, str, str], ...] = (
    ("tracking.rmse_n", "RMS tracking error", "N"),
    ("hysteresis.loop_area_an_mean", "hysteresis loop area", "A N"),
    ("hysteresis.max_branch_gap_a", "largest branch gap", "A"),
)
DEFAULT_BINS = 5
MEASURE = (
    "effect = range (max - min) of the mean metric across a parameter's levels (grid) or its "
    "quantile bins of equal counts (random), over complete runs, other parameters, subjects and "
    "seeds pooled; rho = Spearman rank correlation of the parameter with the metric over the "
    "same runs"
)


def _num(value: Any) -> float | None:
    if value is None:
        return None
    v = float(value)
    return v if math.isfinite(v) else None


def levels_of(frame: pd.DataFrame, column: str, kind: str, bins: int = DEFAULT_BINS) -> tuple[pd.Series, list[Any]]:
    """Each run's level of ``column`` (a value for a grid parameter, a bin for a random one)
    and the levels in order (values, or ``[low, high]`` bin edges)."""
    import numpy as np
    import pandas as pd

    x = frame[column]
    numeric = pd.api.types.is_numeric_dtype(x) and not pd.api.types.is_bool_dtype(x)
    if kind != "random" or not numeric:
        order = sorted(x.dropna().unique().tolist(), key=lambda v: (isinstance(v, str), v))
        return x, order
    edges = np.unique(np.quantile(x.to_numpy(dtype=float), np.linspace(0.0, 1.0, bins + 1)))
    if edges.size < 2:
        return x, sorted(x.unique().tolist())
    codes = pd.cut(x, edges, include_lowest=True, labels=False)
    levels = [[float(edges[i]), float(edges[i + 1])] for i in range(edges.size - 1)]
    return codes.map(lambda c: None if pd.isna(c) else int(c)), levels


def spearman_rho(x: pd.Series, y: pd.Series) -> float | None:
    """Spearman's rank correlation (Pearson's on average ranks); ``None`` without variation."""
    if len(x) < 3 or x.nunique() < 2 or y.nunique() < 2:
        return None
    return _num(x.rank().corr(y.rank()))


def sensitivity(frame: pd.DataFrame, column: str, metric: str, kind: str, bins: int = DEFAULT_BINS) -> dict[str, Any]:
    """The effect of ``column`` on ``metric`` (see the module docstring): the levels (bins) come
    from every run (the sweep's design), the means, their range and Spearman's rho from the
    complete runs; each level also counts its aborted runs."""
    import pandas as pd

    key, levels = levels_of(frame, column, kind, bins)
    complete = frame["status"] == "complete"
    ok = complete & frame[metric].notna()
    out_levels = []
    for i, level in enumerate(levels):
        at = key == (i if isinstance(level, list) else level)
        y = frame.loc[at & ok, metric]
        out_levels.append(
            {
                "level": level if not hasattr(level, "item") else level.item(),
                "n": int(y.size),
                "aborted": int((at & ~complete).sum()),
                "mean": _num(y.mean()) if y.size else None,
                "sd": _num(y.std(ddof=1)) if y.size > 1 else None,
            }
        )
    with_mean = [lv for lv in out_levels if lv["mean"] is not None]
    means = [float(lv["mean"]) for lv in with_mean]
    lowest = min(with_mean, key=lambda lv: float(lv["mean"])) if with_mean else None
    highest = max(with_mean, key=lambda lv: float(lv["mean"])) if with_mean else None
    x = frame.loc[ok, column]
    numeric = pd.api.types.is_numeric_dtype(x) and not pd.api.types.is_bool_dtype(x)
    return {
        "parameter": column,
        "kind": kind,
        "levels": len(out_levels),
        "effect": (max(means) - min(means)) if len(means) > 1 else None,
        "spearman_rho": spearman_rho(x, frame.loc[ok, metric]) if numeric else None,
        "lowest_mean_at": lowest["level"] if lowest else None,
        "highest_mean_at": highest["level"] if highest else None,
        "level_means": out_levels,
    }


def factors(table: SweepTable) -> list[tuple[str, str]]:
    """(column, kind) of every factor of the sweep: the swept parameters, and the subjects
    when there are several."""
    out = [(p["column"], p["kind"]) for p in table.parameters]
    if table.frame["subject"].nunique() > 1:
        out.append(("subject", "subject"))
    return out


def summarize(table: SweepTable, bins: int = DEFAULT_BINS) -> dict[str, Any]:
    """The ``exo-sweep-summary/1`` document of a sweep table."""
    frame = table.frame
    complete = frame[frame["status"] == "complete"]
    statuses = {str(k): int(v) for k, v in frame["status"].value_counts().items()}
    # the reasons without their numbers ("cable force # N above the hard limit"), counted
    stopped = frame.loc[frame["status"] != "complete", "abort_reason"].fillna("").astype(str)
    kinds = stopped.str.replace(r"-?\d+(\.\d+)?", "#", regex=True)
    reasons = {str(k): int(v) for k, v in kinds.value_counts().items()}
    metrics: dict[str, Any] = {}
    for metric, label, unit in TARGETS:
        if metric not in frame.columns:
            continue
        y = complete[metric].dropna()
        ranked = [sensitivity(frame, col, metric, kind, bins) for col, kind in factors(table)]
        ranked.sort(key=lambda r: -(r["effect"] if r["effect"] is not None else -math.inf))
        metrics[metric] = {
            "label": label,
            "unit": unit,
            "overall": {
                "n": int(y.size),
                "mean": _num(y.mean()) if y.size else None,
                "median": _num(y.median()) if y.size else None,
                "min": _num(y.min()) if y.size else None,
                "max": _num(y.max()) if y.size else None,
            },
            "sensitivity": ranked,
        }
    meta = table.meta
    return {
        "schema": SUMMARY_SCHEMA,
        "path": str(table.path),
        "name": meta.get("name"),
        "protocol": meta.get("protocol_name"),
        "control_mode": meta.get("control_mode"),
        "cycles": meta.get("cycles"),
        "software_version": meta.get("software_version"),
        "runs": int(len(frame)),
        "complete": int(len(complete)),
        "aborted": int(len(frame) - len(complete)),
        "statuses": statuses,
        "abort_reasons": reasons,
        "subjects": meta.get("subjects"),
        "seeds": meta.get("seeds"),
        "parameters": table.parameters,
        "bins": bins,
        "measure": MEASURE,
        "metrics": metrics,
    }


def fmt_level(level: Any) -> str:
    """A level for a table or a tick label: ``0.06``, ``0.005-0.008`` (a bin), ``S2``."""
    if level is None:
        return "-"
    if isinstance(level, list):
        return f"{level[0]:.3g}–{level[1]:.3g}"
    if isinstance(level, float):
        return f"{level:.3g}"
    return str(level)


def _f(value: float | None, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def print_summary(doc: dict[str, Any]) -> None:
    """The summary as readable tables on the terminal."""
    from rich.console import Console
    from rich.table import Table

    console = Console(highlight=False)
    if not console.is_terminal:
        console = Console(highlight=False, width=120)  # a pipe or a file: do not squeeze
    mode = "control mode swept" if doc["control_mode"] == "swept" else doc["control_mode"]
    cycles = "cycles swept" if doc["cycles"] == "swept" else f"{doc['cycles']} cycle(s) per run"
    console.print(f"sweep {doc['name']} ({doc['path']}): protocol {doc['protocol']}, {mode}, {cycles}")
    console.print(f"{doc['runs']} runs: {doc['complete']} complete, {doc['aborted']} aborted")
    for reason, n in doc["abort_reasons"].items():
        console.print(f"  aborted ({n} run{'s' if n != 1 else ''}): {reason or 'no reason recorded'}")
    if any("#" in r for r in doc["abort_reasons"]):
        console.print("  (# stands for a number that differs from run to run)")
    metrics = doc["metrics"]
    if "tracking.rmse_n" in metrics:
        m = metrics["tracking.rmse_n"]
        o = m["overall"]
        console.print(
            f"RMS tracking error over the complete runs: mean {_f(o['mean'], 2)} N, median "
            f"{_f(o['median'], 2)} N, range {_f(o['min'], 2)}-{_f(o['max'], 2)} N"
        )
        table = Table(title="Which parameters move the RMS tracking error (tracking.rmse_n)", title_justify="left")
        for col, justify in (
            ("#", "right"),
            ("parameter", "left"),
            ("levels", "right"),
            ("effect N", "right"),
            ("Spearman rho", "right"),
            ("lowest mean N, at", "left"),
            ("highest mean N, at", "left"),
        ):
            # a long parameter name folds onto two lines; the numbers never wrap
            table.add_column(col, justify=justify, no_wrap=col != "parameter", overflow="fold")  # type: ignore[arg-type]
        for i, r in enumerate(m["sensitivity"], 1):
            word = {"grid": "value", "random": "bin", "subject": "subject"}[r["kind"]] + (
                "s" if r["levels"] != 1 else ""
            )
            low = next((lv for lv in r["level_means"] if lv["level"] == r["lowest_mean_at"]), None)
            high = next((lv for lv in r["level_means"] if lv["level"] == r["highest_mean_at"]), None)
            table.add_row(
                str(i),
                r["parameter"],
                f"{r['levels']} {word}",
                _f(r["effect"], 2),
                _f(r["spearman_rho"], 3),
                f"{_f(low['mean'], 2)} at {fmt_level(r['lowest_mean_at'])}" if low else "-",
                f"{_f(high['mean'], 2)} at {fmt_level(r['highest_mean_at'])}" if high else "-",
            )
        console.print(table)
    else:
        console.print("note: the table does not keep tracking.rmse_n; no tracking-error ranking.")
    hyst = [k for k in ("hysteresis.loop_area_an_mean", "hysteresis.max_branch_gap_a") if k in metrics]
    if hyst:
        table = Table(title="Hysteresis loop width (complete runs), by parameter", title_justify="left")
        table.add_column("parameter", overflow="fold")
        for k in hyst:
            unit = metrics[k]["unit"]
            short = "loop area" if "area" in k else "branch gap"
            table.add_column(f"{short}\neffect {unit}", justify="right")
            table.add_column(f"{short}\nrho", justify="right")
        rows: dict[str, list[str]] = {}
        for k in hyst:
            for r in metrics[k]["sensitivity"]:
                rows.setdefault(r["parameter"], []).extend(
                    [_f(r["effect"], 3 if "gap" in k else 1), _f(r["spearman_rho"], 3)]
                )
        for name, cells in rows.items():
            table.add_row(name, *cells)
        console.print(table)
    console.print(f"measure: {doc['measure']}.")


def analyze_sweep_command(paths: list[Path], *, json_out: bool, csv_path: Path | None, echo: Any = print) -> None:
    """``exo analyze SWEEP.parquet``: print the summary (tables, or ``--json``)."""
    import json

    from exo_cli.sweep.results import read_sweep

    sweeps = [p for p in paths if p.suffix == ".parquet"]
    if len(sweeps) != len(paths) or len(sweeps) != 1:
        raise ExoError("give one sweep table (.parquet) alone; trial files are analysed separately.", exit_code=2)
    if csv_path is not None:
        raise ExoError(
            "--csv writes the per-cycle table of trial files; a sweep table is already a table.", exit_code=2
        )
    doc = summarize(read_sweep(sweeps[0]))
    if json_out:
        echo(json.dumps(doc, indent=2, allow_nan=False))
    else:
        print_summary(doc)
