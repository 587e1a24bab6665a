"""Variance-based (Sobol') sensitivity indices of a sweep's outcomes.

A sweep with ``[sampling] method = "sobol"`` runs Saltelli's design (``SALib.sample.sobol``,
:mod:`exo_cli.sweep.sampling`): ``N`` base samples give ``N (d + 2)`` points in SALib's order.
Here each point's outcome is its mean over the sweep's subjects and seeds (the indices then say
how much of the variance *of that mean* each parameter explains), and
:func:`SALib.analyze.sobol.analyze` gives per parameter the first-order index S1 (the share of
the variance it explains alone) and the total index ST (alone and through every interaction),
with SALib's bootstrap 95 % confidence intervals (``num_resamples`` resamples of the base
samples; SALib reports the interval as S +- z_0.975 x the resamples' SD) [Saltelli et al.,
Comput. Phys. Commun. 181 (2010) 259-270: the estimators; Jansen 1999 for ST].

ST - S1 large: the parameter acts through interactions; ST near 0: it can be fixed anywhere in its
range without changing the outcome.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from exo_cli.errors import ExoError

if TYPE_CHECKING:
    from exo_cli.sweep.results import SweepTable

SCHEMA = "exo-sensitivity/1"

#: the outcomes analysed by default: RMS tracking error, hysteresis loop area, peak force (the
#: peak of the force reference the loop tracks: metrics.md has no peak of the measured force)
OUTCOMES: tuple[tuple[str, str, str], ...] = (
    ("tracking.rmse_n", "RMS tracking error", "N"),
    ("hysteresis.loop_area_an_mean", "Loop area", "A N"),
    ("tracking.peak_ref_n", "Peak force (reference)", "N"),
)

DEFAULT_RESAMPLES = 1000


def sobol_design(table: SweepTable) -> tuple[list[str], int]:
    """The random parameters (in the design's order) and the base sample count of a Sobol'
    sweep table; one sentence naming the file otherwise."""
    meta = table.meta
    sampling = meta.get("sampling") or {}
    if not isinstance(sampling, dict) or sampling.get("method") != "sobol":
        raise ExoError(
            f'{table.path}: not a Sobol\' sweep (its sweep file needs [sampling] method = "sobol"); '
            "--sensitivity reads only such tables."
        )
    names = [str(p["column"]) for p in meta.get("parameters", []) if p.get("kind") == "random"]
    n = sampling.get("samples")
    if not isinstance(n, int) or n < 1 or len(names) < 2:
        raise ExoError(f"{table.path}: its exo_sweep metadata does not describe a Sobol' design.")
    points = int(meta.get("points", -1))
    if points != n * (len(names) + 2):
        raise ExoError(
            f"{table.path}: {points} points, where a Sobol' design of {n} samples of {len(names)} parameters "
            f"has {n * (len(names) + 2)}."
        )
    return names, n


def point_means(table: SweepTable, outcome: str, points: int) -> Any:
    """The outcome's mean over subjects and seeds at each point, in point order (numpy array);
    one sentence naming the file if a point has no value (an aborted run, a missing column)."""
    import numpy as np

    frame = table.frame
    if outcome not in frame.columns:
        raise ExoError(f"{table.path}: the sweep table does not keep {outcome}.")
    values = frame.groupby("point")[outcome].agg(lambda s: s.mean() if s.notna().all() else math.nan)
    y = values.reindex(range(points)).to_numpy(dtype=np.float64)
    missing = int(np.count_nonzero(~np.isfinite(y)))
    if missing:
        raise ExoError(
            f"{table.path}: {missing} of {points} points have no {outcome} in every run (stopped runs); "
            "Sobol' indices need the whole design."
        )
    return y


def sobol_indices(
    table: SweepTable,
    outcomes: tuple[str, ...] | None = None,
    *,
    resamples: int = DEFAULT_RESAMPLES,
    seed: int = 1,
) -> dict[str, Any]:
    """First-order and total Sobol' indices with 95 % CIs per outcome (``exo-sensitivity/1``).
    ``seed``: the bootstrap's, at least 1. SALib's ``analyze`` seeds its resampling only with a
    true seed (``if seed:``): 0, this function's former default, left the CIs to numpy's global
    generator, so two runs on one table printed different CIs."""
    import numpy as np

    if seed < 1:
        raise ValueError(f"the bootstrap's seed must be at least 1 (SALib takes {seed} as no seed)")

    names, n = sobol_design(table)  # before SALib: a table of another sweep needs no SALib
    try:
        from SALib.analyze import sobol
    except ModuleNotFoundError:
        raise ExoError("Sobol' indices need SALib: pip install 'exo-cli[sweep]'.") from None
    d = len(names)
    points = n * (d + 2)
    wanted = outcomes or tuple(o for o, _, _ in OUTCOMES if o in table.frame.columns)
    if not wanted:  # an analytic model's outcomes: every numeric metric it kept
        frame = table.frame
        wanted = tuple(
            str(m) for m in table.meta.get("metrics", []) if m in frame.columns and frame[m].dtype.kind in "fi"
        )
    if not wanted:
        raise ExoError(f"{table.path}: the sweep table keeps none of {', '.join(o for o, _, _ in OUTCOMES)}.")
    problem = {"num_vars": d, "names": names, "bounds": [[0.0, 1.0]] * d}
    doc: dict[str, Any] = {
        "schema": SCHEMA,
        "table": str(table.path),
        "name": table.meta.get("name", ""),
        "base_samples": n,
        "points": points,
        "runs_per_point": int(len(table.frame) // max(points, 1)),
        "parameters": names,
        "resamples": resamples,
        "bootstrap_seed": seed,
        "conf_level": 0.95,
        "outcomes": {},
    }
    for outcome in wanted:
        y = point_means(table, outcome, points)
        entry: dict[str, Any] = {"variance": float(np.var(y, ddof=1)), "mean": float(np.mean(y))}
        if not entry["variance"] > 0.0:
            entry["indices"] = []
            entry["note"] = "the outcome does not vary over the design"
            doc["outcomes"][outcome] = entry
            continue
        res = sobol.analyze(problem, y, calc_second_order=False, num_resamples=resamples, conf_level=0.95, seed=seed)
        rows: list[dict[str, Any]] = []
        for i, name in enumerate(names):
            s1, s1c, st, stc = (float(res[k][i]) for k in ("S1", "S1_conf", "ST", "ST_conf"))
            rows.append(
                {
                    "parameter": name,
                    "S1": s1,
                    "S1_low": s1 - s1c,
                    "S1_high": s1 + s1c,
                    "ST": st,
                    "ST_low": st - stc,
                    "ST_high": st + stc,
                }
            )
        rows.sort(key=lambda r: -float(r["ST"]))
        entry["indices"] = rows
        doc["outcomes"][outcome] = entry
    return doc


def label(outcome: str) -> tuple[str, str]:
    """(label, unit) of an outcome for tables and figures."""
    for o, lab, unit in OUTCOMES:
        if o == outcome:
            return lab, unit
    return outcome, ""
