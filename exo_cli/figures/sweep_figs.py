"""Figures of a sweep table (``exo plot-figures SWEEP.parquet``): how the RMS tracking error and
the hysteresis loop width (loop area, largest branch gap) respond to each swept parameter, and
a summary of the effects.

The table comes in ``ctx.extra["sweep"]`` (:class:`exo_cli.sweep.results.SweepTable`). The
level means, their range (the effect) and Spearman's rho drawn here are those of
:mod:`exo_cli.sweep.summary`, so a number on a figure is the number ``exo analyze`` prints.
Only complete runs are drawn (a safety-stopped run's metrics cover only its cycles before the
stop); the number of aborted runs is written on the figure when there are any.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, cast

from exo_cli.figures.registry import FigureContext, register
from exo_cli.figures.style import COLORS, FONT_PT, Width, annotate_box, new_figure, publication_style
from exo_cli.figures.trial_figs import FigureUnavailableError

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from exo_cli.sweep.results import SweepTable

RMSE = ("tracking.rmse_n", "RMS tracking error", "N")
LOOP = ("hysteresis.loop_area_an_mean", "Loop area", "A N")
GAP = ("hysteresis.max_branch_gap_a", "Largest branch gap", "A")
MEAN_COLOR = COLORS["force"]
RUN_COLOR = COLORS["grey"]


def _table(ctx: FigureContext, metrics: tuple[tuple[str, str, str], ...]) -> SweepTable:
    table = ctx.extra.get("sweep")
    if table is None:
        raise FigureUnavailableError("it needs a sweep table (exo plot-figures SWEEP.parquet)")
    missing = [m for m, _, _ in metrics if m not in table.frame.columns]
    if missing:
        raise FigureUnavailableError(f"the sweep table does not keep {', '.join(missing)}")
    if not (table.frame["status"] == "complete").any():
        raise FigureUnavailableError("the sweep has no complete run")
    return cast("SweepTable", table)


def _factors(table: SweepTable) -> list[dict[str, Any]]:
    """The swept parameters (and the subjects when several), with what an axis needs."""
    from exo_cli.sweep.summary import factors

    meta = {p["column"]: p for p in table.parameters}
    out = []
    for column, kind in factors(table):
        p = meta.get(column, {"unit": "", "log": False, "dtype": "string"})
        out.append(
            {
                "column": column,
                "kind": kind,
                "unit": p.get("unit", ""),
                "log": bool(p.get("log")),
                "numeric": p.get("dtype") in ("float64", "int64"),
            }
        )
    return out


def _xlabel(f: dict[str, Any]) -> str:
    """The column name (a dotted key path) and its unit; a long path breaks after a dot."""
    if f["kind"] == "subject":
        return "Subject (id)"
    unit = (f["unit"] if f["unit"] and f["unit"] != "1" else "1") if f["numeric"] else "choice"
    name = f["column"]
    if len(name) > 30 and "." in name:
        cut = name.rfind(".", 0, len(name) - 8) + 1 or name.find(".") + 1
        name = f"{name[:cut]}\n{name[cut:]}"
    return f"{name} ({unit})"


def _jitter(n: int, width: float) -> Any:
    import numpy as np

    return np.random.default_rng(0).uniform(-width, width, n)  # fixed seed: the same figure each time


def _panel(ax: Axes, table: SweepTable, f: dict[str, Any], metric: tuple[str, str, str], show_box: bool) -> None:
    """Every complete run (grey dots), the level means with +-1 SD (blue), rho and the effect."""
    import numpy as np

    from exo_cli.sweep.summary import fmt_level, sensitivity

    name, _, unit = metric
    frame = table.frame
    runs = frame[(frame["status"] == "complete") & frame[name].notna()]
    s = sensitivity(frame, f["column"], name, f["kind"])
    y = runs[name].to_numpy(dtype=float)
    levels = s["level_means"]
    if f["numeric"]:
        x = runs[f["column"]].to_numpy(dtype=float)
        if f["kind"] == "grid":
            xs = np.array([lv["level"] for lv in levels], dtype=float)
            step = np.diff(np.log(xs) if f["log"] else xs).min() if xs.size > 1 else 1.0
            j = _jitter(x.size, 0.12 * step)
            x = x * np.exp(j) if f["log"] else x + j
        else:
            edges = [lv["level"] for lv in levels]
            xs = np.array([math.sqrt(a * b) if f["log"] and a > 0 else 0.5 * (a + b) for a, b in edges])
        if f["log"]:
            ax.set_xscale("log")
        if f["kind"] == "grid" and xs.size <= 7:
            ax.set_xticks(xs, [fmt_level(float(v)) for v in xs])
            ax.set_xticks([], minor=True)
        elif f["log"]:
            from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

            ax.xaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
            ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            ax.xaxis.set_minor_formatter(NullFormatter())
    else:
        order = [lv["level"] for lv in levels]
        pos = {v: i for i, v in enumerate(order)}
        x = runs[f["column"]].map(pos).to_numpy(dtype=float) + _jitter(len(runs), 0.15)
        xs = np.arange(len(order), dtype=float)
        ax.set_xticks(xs, [fmt_level(v) for v in order])
        ax.set_xlim(-0.6, len(order) - 0.4)
        ax.grid(False, axis="x")
    ax.plot(
        x,
        y,
        linestyle="none",
        marker="o",
        markersize=1.6,
        color=RUN_COLOR,
        alpha=0.35,
        markeredgewidth=0,
        label="runs",
        rasterized=len(y) > 2000,
    )
    means = np.array([np.nan if lv["mean"] is None else lv["mean"] for lv in levels], dtype=float)
    sds = np.array([0.0 if lv["sd"] is None else lv["sd"] for lv in levels], dtype=float)
    ax.errorbar(
        xs,
        means,
        yerr=sds,
        color=MEAN_COLOR,
        marker="o",
        markersize=3,
        linewidth=1.0,
        elinewidth=0.7,
        capsize=1.5,
        label="mean ± 1 SD",
        zorder=3,
    )
    ax.set_xlabel(_xlabel(f))
    if show_box:
        # the box goes in the upper corner over the lower half of the level means
        half = len(means) // 2
        left, right = means[:half][np.isfinite(means[:half])], means[half:][np.isfinite(means[half:])]
        loc = "upper left" if left.size and right.size and right.mean() > left.mean() else "upper right"
        lines = [] if s["spearman_rho"] is None else [f"ρ = {s['spearman_rho']:+.2f}".replace("-", "−")]
        lines.append("effect –" if s["effect"] is None else f"effect {s['effect']:.3g} {unit}")
        annotate_box(ax, "\n".join(lines), loc=loc)
    top = np.nanmax(np.concatenate([y, means + sds])) if y.size else 1.0
    ax.set_ylim(bottom=0.0, top=top * 1.45 if show_box else top * 1.05)  # room for the box


def _grid_figure(ctx: FigureContext, table: SweepTable, metrics: tuple[tuple[str, str, str], ...]) -> Figure:
    factors = _factors(table)
    if not factors:
        raise FigureUnavailableError("the sweep varies no parameter")
    if len(metrics) == 1:
        ncols = min(len(factors), 3)
        nrows = math.ceil(len(factors) / ncols)
        cells = [(i // ncols, i % ncols, f, metrics[0]) for i, f in enumerate(factors)]
    else:
        ncols, nrows = len(factors), len(metrics)
        cells = [(r, c, f, m) for r, m in enumerate(metrics) for c, f in enumerate(factors)]
    width: Width = ctx.extra.get("width") or ("double" if ncols > 1 else "single")
    from exo_cli.figures.style import width_in

    w = width_in(width)
    fig, axes = new_figure(
        width, aspect=min(1.3, (2.05 * nrows + 0.25) / w), nrows=nrows, ncols=ncols, squeeze=False, sharey="row"
    )
    used = set()
    for r, c, f, m in cells:
        ax = axes[r][c]
        used.add((r, c))
        _panel(ax, table, f, m, show_box=True)
        if c == 0:
            ax.set_ylabel(f"{m[1]} ({m[2]})")
    for r in range(nrows):
        for c in range(ncols):
            if (r, c) not in used:
                axes[r][c].set_visible(False)
    frame = table.frame
    aborted = int((frame["status"] != "complete").sum())
    note = f"; {aborted} aborted runs not drawn" if aborted else ""
    fig.suptitle(
        f"{table.meta.get('name', '')}: {int((frame['status'] == 'complete').sum())} complete runs{note}",
        fontsize=FONT_PT,
    )
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=2)
    return fig


@register(
    "sweep_rmse",
    description="Sweep: RMS tracking error vs each swept parameter (every complete run, level "
    "means ± SD, Spearman rho, effect = range of the means)",
    needs_trials=False,
    needs=("sweep",),
)
def sweep_rmse(ctx: FigureContext) -> Figure:
    table = _table(ctx, (RMSE,))
    with publication_style():
        return _grid_figure(ctx, table, (RMSE,))


@register(
    "sweep_hysteresis",
    description="Sweep: hysteresis loop width (loop area and largest branch gap between motor "
    "current branches) vs each swept parameter",
    needs_trials=False,
    needs=("sweep",),
)
def sweep_hysteresis(ctx: FigureContext) -> Figure:
    table = _table(ctx, (LOOP, GAP))
    with publication_style():
        return _grid_figure(ctx, table, (LOOP, GAP))


@register(
    "sweep_sensitivity",
    description="Sweep: effect of each swept parameter (range of its level means) on the RMS "
    "tracking error, the loop area and the branch gap, with Spearman rho",
    needs_trials=False,
    needs=("sweep",),
)
def sweep_sensitivity(ctx: FigureContext) -> Figure:
    import numpy as np

    from exo_cli.sweep.summary import summarize

    given = ctx.extra.get("sweep")
    columns = set(given.frame.columns) if given is not None else set()
    metrics = tuple(m for m in (RMSE, LOOP, GAP) if m[0] in columns) or (RMSE,)
    table = _table(ctx, metrics)
    doc = summarize(table)
    order = [r["parameter"] for r in doc["metrics"][metrics[0][0]]["sensitivity"]][::-1]
    with publication_style():
        width: Width = ctx.extra.get("width") or "double"
        fig, axes = new_figure(
            width, aspect=min(0.9, 0.16 + 0.075 * len(order)), ncols=len(metrics), sharey=True, squeeze=False
        )
        for ax, (name, label, unit) in zip(axes[0], metrics, strict=True):
            rows = {r["parameter"]: r for r in doc["metrics"][name]["sensitivity"]}
            effect = np.array([rows[p]["effect"] or 0.0 for p in order])
            rho = [rows[p]["spearman_rho"] for p in order]
            colors = [COLORS["grey"] if r is None else (COLORS["fit"] if r > 0 else COLORS["force"]) for r in rho]
            yy = np.arange(len(order))
            ax.barh(yy, effect, color=colors, height=0.6)
            for yi, e, r in zip(yy, effect, rho, strict=True):
                text = "" if r is None else f"ρ {r:+.2f}".replace("-", "−")
                ax.text(e, yi, f" {text}", va="center", ha="left", fontsize=FONT_PT - 2)
            ax.set_xlim(0, max(effect.max(), 1e-12) * 1.45)
            ax.set_xlabel(f"{label}: effect ({unit})")
            ax.grid(False, axis="y")
        axes[0][0].set_yticks(np.arange(len(order)), order)
        fig.suptitle(
            f"{table.meta.get('name', '')}: effect of each parameter = range of its level means\n"
            "ρ = Spearman rank correlation; red: rises with the parameter, blue: falls, grey: subjects",
            fontsize=FONT_PT,
        )
    return fig


@register(
    "sweep_sobol",
    description="Sobol' sweep: first-order (S1) and total (ST) Sobol' indices of each parameter with their "
    "bootstrap 95 % CIs, sorted by ST, per outcome (exo analyze --sensitivity)",
    needs_trials=False,
    needs=("sweep",),
)
def sweep_sobol(ctx: FigureContext) -> Figure:
    import numpy as np

    from exo_cli.analysis.sensitivity import label, sobol_indices
    from exo_cli.errors import ExoError

    table = ctx.extra.get("sweep")
    if table is None:
        raise FigureUnavailableError("it needs a sweep table (exo plot-figures SWEEP.parquet)")
    try:
        doc = sobol_indices(table)
    except ExoError as err:
        raise FigureUnavailableError(str(err).split(": ", 1)[-1]) from None
    outcomes = [(o, e) for o, e in doc["outcomes"].items() if e["indices"]]
    if not outcomes:
        raise FigureUnavailableError("no outcome varies over the design")
    n = len(doc["parameters"])
    with publication_style():
        width: Width = ctx.extra.get("width") or "double"
        fig, axes = new_figure(width, aspect=min(1.0, 0.2 + 0.06 * n), ncols=len(outcomes), sharey=False, squeeze=False)
        for ax, (outcome, entry) in zip(axes[0], outcomes, strict=True):
            rows = entry["indices"][::-1]  # largest ST at the top
            yy = np.arange(len(rows))
            for key, off, color, name in (
                ("ST", 0.18, COLORS["force"], "ST (total)"),
                ("S1", -0.18, COLORS["fit"], "S1 (first order)"),
            ):
                val = np.array([r[key] for r in rows])
                lo = np.array([r[f"{key}_low"] for r in rows])
                hi = np.array([r[f"{key}_high"] for r in rows])
                ax.barh(yy + off, val, height=0.34, color=color, label=name)
                ax.errorbar(
                    val, yy + off, xerr=[val - lo, hi - val], fmt="none", ecolor="black", elinewidth=0.6, capsize=1.5
                )
            # the plant's keys without their prefix (the panels keep their width)
            names = [r["parameter"].removeprefix("subjects.*.").removeprefix("plant.") for r in rows]
            ax.set_yticks(yy, names)
            lab, _unit = label(outcome)
            ax.set_xlabel(f"{lab}: Sobol' index")
            ax.set_xlim(
                min(0.0, min(r["S1_low"] for r in rows)) - 0.02, max(1.0, max(r["ST_high"] for r in rows)) + 0.02
            )
            ax.grid(False, axis="y")
        handles, labels = axes[0][0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncols=2)
        fig.suptitle(
            f"{doc['name']}: Sobol' indices ({doc['base_samples']} base samples, {doc['points']} points), "
            "bars 95 % bootstrap CIs",
            fontsize=FONT_PT,
        )
    return fig
