"""The paper's trial figures (Sec. VI: Fig. 11, 12, 13) and a closed- vs open-loop comparison.

Each is one function registered by name (``exo plot-figures --only fig12``). They draw from the
samples of complete cycles exactly as ``exo analyze`` selects them (:func:`prepare_trial`), tell
the branches apart and resample the cycles with the analysis functions, and every number written
on a figure is read from the ``exo-analysis/1`` document (``ctx.analysis``; computed from the
trials when absent), per control mode (``by_mode``), so it is the number ``exo analyze`` prints.

Fig. 12 and Fig. 13 show the closed-loop trials when any are given (the paper's figures are
closed loop), else the trials of the one mode given; Fig. 11 draws one panel per mode.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from exo_cli.errors import ExoError
from exo_cli.figures.registry import FigureContext, register
from exo_cli.figures.style import (
    COLORS,
    annotate_box,
    axis_label,
    new_figure,
    publication_style,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from exo_cli.analysis.report import PreparedTrial

MODE_ORDER = ("closed-loop", "open-loop")
MODE_TITLE = {
    "closed-loop": "Closed loop (force feedback)",
    "open-loop": "Open loop (current only)",
}
#: draw every n-th sample in dense scatter plots (the numbers use every sample)
SCATTER_EVERY = 4


class FigureUnavailableError(ExoError):
    """The inputs of a figure are not there (e.g. a comparison given only one control mode)."""

    exit_code = 1


def _analysis(ctx: FigureContext) -> dict[str, Any]:
    if ctx.analysis is None:
        from exo_cli.analysis.report import analyze_trials

        ctx.analysis = analyze_trials(ctx.trials)
    return ctx.analysis


def _by_mode(ctx: FigureContext) -> dict[str, list[PreparedTrial]]:
    """The prepared trials with complete cycles, by control mode, closed loop first."""
    from exo_cli.analysis.report import prepare_trial

    cache = ctx.extra.get("_prepared")
    if cache is None:
        cache = [prepare_trial(t) for t in ctx.trials]
        ctx.extra["_prepared"] = cache
    groups: dict[str, list[PreparedTrial]] = {}
    for p in cache:
        if p.cycle_ids.size:
            groups.setdefault(p.control_mode, []).append(p)
    if not groups:
        raise FigureUnavailableError("no trial with a complete cycle to draw.")
    order = [m for m in MODE_ORDER if m in groups] + sorted(set(groups) - set(MODE_ORDER))
    return {m: groups[m] for m in order}


def _primary(ctx: FigureContext) -> tuple[str, list[PreparedTrial]]:
    groups = _by_mode(ctx)
    mode = "closed-loop" if "closed-loop" in groups else next(iter(groups))
    return mode, groups[mode]


def _mode_block(ctx: FigureContext, mode: str) -> dict[str, Any]:
    return dict(_analysis(ctx)["by_mode"][mode])


def _width(ctx: FigureContext, default: str) -> Any:
    return ctx.extra.get("width") or default


def _who(block: dict[str, Any], trials: list[PreparedTrial]) -> str:
    subjects = sorted({str(p.trial.attrs.get("subject", "")) for p in trials})
    n_sub = len(subjects)
    return f"{block['cycles']} cycles, {n_sub} subject{'s' if n_sub != 1 else ''}"


def _fmt(value: Any, digits: int) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{value:.{digits}f}"


@register(
    "fig11",
    description="Fig. 11: motor current vs delivered cable force, loading and unloading "
    "branches; closed and open loop side by side when both are given",
    needs_trials=True,
)
def fig11(ctx: FigureContext) -> Figure:
    """Current (A) against force (N), samples coloured by branch (the sign of the smoothed
    force's derivative, as the hysteresis metrics define it), the per-bin branch means as lines,
    and the loop area and branch gap from the analysis."""
    import numpy as np

    from exo_cli.analysis.hysteresis import (
        segment_branch_bins,
        segment_savgol_derivative,
        smoothing_window,
    )

    groups = _by_mode(ctx)
    n = len(groups)
    with publication_style():
        fig, axes = new_figure(
            _width(ctx, "double" if n > 1 else "single"),
            aspect=0.42 if n > 1 else 0.78,
            ncols=n,
            sharex=True,
            sharey=True,
            squeeze=False,
        )
        for ax, (mode, trials) in zip(axes[0], groups.items(), strict=True):
            for p in trials:
                slope = segment_savgol_derivative(p.force, p.starts, smoothing_window(p.rate_hz))
                sel = slice(None, None, SCATTER_EVERY)
                f, i, d = p.force[sel], p.motor_current[sel], slope[sel]
                for branch, mask in (("loading", d > 0), ("unloading", d < 0)):
                    ax.plot(
                        f[mask],
                        i[mask],
                        linestyle="none",
                        marker=".",
                        markersize=0.8,
                        markeredgewidth=0,
                        alpha=0.35,
                        color=COLORS[branch],
                        rasterized=True,
                    )
            # per-bin branch means over all cycles of this mode (the bins the gap is taken on)
            centers, load, unload = [], [], []
            for p in trials:
                slope = segment_savgol_derivative(p.force, p.starts, smoothing_window(p.rate_hz), scaled=False)
                bins = segment_branch_bins(p.force, p.motor_current, slope, p.starts)
                centers.append(bins.centers)
                load.append(bins.loading_a)
                unload.append(bins.unloading_a)
            c = np.nanmean(np.vstack(centers), axis=0)
            with np.errstate(all="ignore"):
                lm = np.nanmean(np.vstack(load), axis=0)
                um = np.nanmean(np.vstack(unload), axis=0)
            ax.plot(
                c,
                lm,
                color=COLORS["loading"],
                marker="o",
                markersize=2.2,
                linewidth=1.0,
                label="loading (force rising)",
            )
            ax.plot(
                c,
                um,
                color=COLORS["unloading"],
                marker="s",
                markersize=2.0,
                linewidth=1.0,
                label="unloading (force falling)",
            )
            hy = _mode_block(ctx, mode)["hysteresis"]
            annotate_box(
                ax,
                f"loop area {_fmt(hy['loop_area_an_mean'], 1)} ± "
                f"{_fmt(hy['loop_area_an_sd'], 1)} A·N\n"
                f"max branch gap {_fmt(hy['max_branch_gap_a'], 2)} A\n"
                f"higher branch: {hy['higher_branch'] or 'n/a'}",
                loc="lower right",
            )
            ax.set_title(f"{MODE_TITLE.get(mode, mode)}, {hy['cycles']} cycles")
            ax.set_xlabel(axis_label("cable force", "N"))
            ax.set_ylim(bottom=min(0.0, ax.get_ylim()[0]))
            ax.set_xlim(left=0.0)
        axes[0][0].set_ylabel(axis_label("motor current", "A"))
        axes[0][0].legend(loc="upper left", markerscale=1.0)
    return fig


@register(
    "fig12",
    description="Fig. 12: cable force vs sin(theta) over all cycles, the desired spring and "
    "the least-squares line with its slope and R^2",
    needs_trials=True,
)
def fig12(ctx: FigureContext) -> Figure:
    """Measured force against sin(trunk angle), one thin line per cycle; the desired spring
    K sin(theta) (K from the protocol) and the fitted line, numbers from the analysis."""
    import numpy as np

    mode, trials = _primary(ctx)
    block = _mode_block(ctx, mode)
    lin = block["linearity"]
    fit, ref = lin["force"], lin["force_ref"]
    k = lin["design_stiffness_n"]
    with publication_style():
        fig, ax = new_figure(_width(ctx, "single"), aspect=0.8)
        first = True
        for p in trials:
            x = np.sin(p.trunk_angle)
            for sl in p.cycle_slices():
                ax.plot(
                    x[sl],
                    p.force[sl],
                    color=COLORS["force"],
                    linewidth=0.35,
                    alpha=0.45,
                    rasterized=True,
                    label=f"measured force ({_who(block, trials)})" if first else None,
                )
                first = False
        xs = np.linspace(0.0, 1.0, 50)
        if fit["slope_n"] is not None:
            sign = "−" if fit["intercept_n"] < 0 else "+"
            ax.plot(
                xs,
                fit["slope_n"] * xs + fit["intercept_n"],
                color=COLORS["fit"],
                linewidth=1.6,
                zorder=3,
                label=f"fit {fit['slope_n']:.1f} sin θ {sign} {abs(fit['intercept_n']):.1f} N, R² = {fit['r2']:.3f}",
            )
        if k is not None:  # on top of the fit, dashed, so that both stay visible
            ax.plot(
                xs,
                k * xs,
                color=COLORS["force_ref"],
                linestyle=(0, (4, 3)),
                linewidth=0.9,
                zorder=4,
                label=f"desired spring {k:g} sin θ",
            )
        annotate_box(
            ax,
            f"reference fit: slope {_fmt(ref['slope_n'], 1)} N, R² = {_fmt(ref['r2'], 3)}\n"
            f"slope / design: {_fmt(lin['slope_deviation_pct'], 1)} % deviation",
            loc="lower right",
        )
        ax.set_xlim(0.0, 1.02)
        ax.set_ylim(bottom=0.0, top=max(ax.get_ylim()[1], 1.0) * 1.22)
        ax.set_xlabel("sin θ (–), θ = trunk flexion angle")
        ax.set_ylabel(axis_label("cable force", "N"))
        ax.set_title(MODE_TITLE.get(mode, mode))
        ax.legend(loc="upper left")
    return fig


def _mean_sd_curves(trials: list[PreparedTrial], name: str, scale: float = 1.0) -> tuple[Any, Any, Any]:
    """Percent grid, mean and SD across all cycles of ``trials`` of channel ``name``."""
    import numpy as np

    from exo_cli.analysis.cycles import mean_sd, resample_cycles

    rows = []
    pct = np.linspace(0.0, 100.0, 101)
    for p in trials:
        pct, m = resample_cycles(getattr(p, name), p.starts, p.time)
        rows.append(m)
    mean, sd = mean_sd(np.vstack(rows) * scale)
    return pct, mean, sd


@register(
    "fig13",
    description="Fig. 13: mean ± SD of the force reference and the measured force over the "
    "cycle (%), the trunk angle below, the RMS tracking error written on it",
    needs_trials=True,
)
def fig13(ctx: FigureContext) -> Figure:
    """Each cycle resampled onto 0-100 % (metrics.md), mean ± SD across cycles; the RMSE is the
    analysis's sample-by-sample value (not the error of the mean curves)."""
    import numpy as np

    mode, trials = _primary(ctx)
    block = _mode_block(ctx, mode)
    tr = block["tracking"]
    with publication_style():
        fig, (ax, ax2) = new_figure(
            _width(ctx, "single"),
            aspect=1.0,
            nrows=2,
            sharex=True,
            gridspec_kw={"height_ratios": [1.6, 1.0]},
        )
        pct, ref_m, _ref_sd = _mean_sd_curves(trials, "force_ref")
        _, f_m, f_sd = _mean_sd_curves(trials, "force")
        _, a_m, a_sd = _mean_sd_curves(trials, "trunk_angle", scale=180.0 / math.pi)
        ax.plot(
            pct,
            ref_m,
            color=COLORS["force_ref"],
            linestyle=(0, (3, 2.5)),
            linewidth=0.9,
            label="reference $F_r$ (mean)",
            zorder=3,
        )
        ax.plot(pct, f_m, color=COLORS["force"], linewidth=1.6, label="measured (mean)")
        ax.fill_between(
            pct, f_m - f_sd, f_m + f_sd, color=COLORS["force"], alpha=0.22, linewidth=0, label="measured ± 1 SD"
        )
        annotate_box(
            ax,
            f"RMSE {_fmt(tr['rmse_n'], 2)} N\n({_fmt(tr['rmse_pct_peak'], 1)} % of {_fmt(tr['peak_ref_n'], 0)} N peak)",
            loc="upper right",
        )
        top = float(np.nanmax(np.concatenate([ref_m, f_m + np.nan_to_num(f_sd)])))
        ax.set_ylim(bottom=min(0.0, float(np.nanmin(f_m - np.nan_to_num(f_sd)))), top=top * 1.45)
        ax.set_ylabel(axis_label("cable force", "N"))
        ax.set_title(f"{MODE_TITLE.get(mode, mode)}, {_who(block, trials)}")
        ax.legend(loc="upper left")
        ax2.plot(pct, a_m, color=COLORS["angle"], linewidth=1.1, label="mean")
        ax2.fill_between(pct, a_m - a_sd, a_m + a_sd, color=COLORS["angle"], alpha=0.25, linewidth=0, label="± 1 SD")
        ax2.set_ylabel(axis_label("trunk angle θ", "deg"))
        ax2.set_xlabel(axis_label("stoop cycle", "%"))
        ax2.set_xlim(0.0, 100.0)
        ax2.set_ylim(
            bottom=min(0.0, float(np.nanmin(a_m - np.nan_to_num(a_sd)))),
            top=float(np.nanmax(a_m + np.nan_to_num(a_sd))) * 1.15,
        )
        ax2.legend(loc="upper right")
    return fig


@register(
    "tracking_comparison",
    description="Closed- vs open-loop force tracking: mean ± SD force and error over the "
    "cycle, RMSE per mode (needs trials of both modes)",
    needs_trials=True,
)
def tracking_comparison(ctx: FigureContext) -> Figure:
    """Left: reference and measured force (mean over cycles) per mode; right: tracking error
    mean ± SD per mode, the legend giving each mode's RMSE from the analysis."""
    groups = _by_mode(ctx)
    if len(groups) < 2:
        raise FigureUnavailableError(
            f"tracking_comparison needs closed-loop and open-loop trials; got {', '.join(groups)} only."
        )
    with publication_style():
        fig, (ax, ax2) = new_figure(_width(ctx, "double"), aspect=0.36, ncols=2, sharex=True)
        for mode, trials in groups.items():
            color = COLORS.get(mode, COLORS["grey"])
            block = _mode_block(ctx, mode)
            tr = block["tracking"]
            pct, ref_m, _ = _mean_sd_curves(trials, "force_ref")
            _, f_m, _ = _mean_sd_curves(trials, "force")
            ax.plot(pct, ref_m, color=color, linestyle="--", linewidth=0.9, label=f"{mode}: reference")
            ax.plot(pct, f_m, color=color, linewidth=1.1, label=f"{mode}: measured")
            e_m, e_sd = _error_curves(trials)
            ax2.fill_between(pct, e_m - e_sd, e_m + e_sd, color=color, alpha=0.2, linewidth=0)
            ax2.plot(
                pct,
                e_m,
                color=color,
                linewidth=1.1,
                label=f"{mode} ({block['cycles']} cycles): RMSE {_fmt(tr['rmse_n'], 2)} N"
                f" ({_fmt(tr['rmse_pct_peak'], 1)} % of peak)",
            )
        ax.set_ylabel(axis_label("cable force", "N"))
        ax.set_xlabel(axis_label("stoop cycle", "%"))
        ax.set_ylim(bottom=0.0, top=ax.get_ylim()[1] * 1.35)
        ax.legend(loc="upper left", ncols=2, fontsize=6.5)
        ax.set_title("Force, mean over cycles")
        ax2.axhline(0.0, color=COLORS["grey"], linewidth=0.6)
        ax2.set_ylabel(axis_label("tracking error $F - F_r$", "N"))
        ax2.set_xlabel(axis_label("stoop cycle", "%"))
        ax2.set_xlim(0.0, 100.0)
        lo, hi = ax2.get_ylim()
        ax2.set_ylim(lo, hi + 0.45 * (hi - lo))
        ax2.legend(loc="upper left")
        ax2.set_title("Tracking error, mean ± 1 SD")
    return fig


def _error_curves(trials: list[PreparedTrial]) -> tuple[Any, Any]:
    import numpy as np

    from exo_cli.analysis.cycles import mean_sd, resample_cycles

    rows = []
    for p in trials:
        _, m = resample_cycles(p.force - p.force_ref, p.starts, p.time)
        rows.append(m)
    return mean_sd(np.vstack(rows))
