"""Bench-experiment figures (design/metrics.md "Bench experiments"): the closed-loop Bode plot of
the force loop and its step response, each with the designed loop's prediction overlaid.

They draw bench trials only (a prescribed reference; stoop trials are left out) from the same
functions as ``exo analyze`` (:mod:`exo_cli.analysis.bench`), and every number written on them
is read from the ``exo-analysis/1`` document's ``bench`` block. The predictions come from
:mod:`exo_cli.analysis.bench_predict` (python-control); ``--plant-params FILE`` predicts from an
identified plant file instead of the simulated plant's own parameters.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from exo_cli.figures.registry import FigureContext, register
from exo_cli.figures.style import COLORS, annotate_box, axis_label, new_figure, publication_style
from exo_cli.figures.trial_figs import FigureUnavailableError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from exo_cli.analysis.bench import BenchFile
    from exo_cli.analysis.bench_predict import Prediction
    from exo_cli.trial.reader import Trial

PRED_STYLE = {"design": dict(color=COLORS["model"], linestyle="--"), "plant": dict(color=COLORS["fit"], linestyle=":")}
#: how long after each step the step-response figure shows
STEP_WINDOW_S = 1.5


def _bench_trials(ctx: FigureContext, kinds: tuple[str, ...]) -> list[tuple[Trial, BenchFile]]:
    """The trials of ``kinds`` with their bench analysis (cached in ``ctx.extra``)."""
    import numpy as np

    from exo_cli.analysis.bench import analyze_bench, bench_kind, excited_band
    from exo_cli.analysis.report import prepare_trial

    cache: list[tuple[Trial, BenchFile]] | None = ctx.extra.get("_bench")
    if cache is None:
        cache = []
        for t in ctx.trials:
            kind = bench_kind(t.attrs.get("config_json"))
            if kind == "impedance":
                continue
            p = prepare_trial(t)
            if not p.cycle_ids.size:
                continue
            inside = np.isin(np.asarray(t.signals["cycle"]), p.cycle_ids)
            cache.append(
                (t, analyze_bench(kind, t.signals, inside, p.rate_hz, excited_band(t.attrs.get("config_json"))))
            )
        ctx.extra["_bench"] = cache
    return [(t, b) for t, b in cache if b.kind in kinds]


def _bench_block(ctx: FigureContext) -> dict[str, Any]:
    if ctx.analysis is None:
        from exo_cli.analysis.report import analyze_trials

        ctx.analysis = analyze_trials(ctx.trials)
    return ctx.analysis.get("bench") or {}


def _predictions(ctx: FigureContext, trial: Trial, freq_hz: Any, t_s: Any) -> tuple[list[Prediction], str | None]:
    """The predictions for ``trial``, or none and why (python-control or the loop model missing)."""
    from exo_cli.analysis.bench_predict import loop_model_available, predict

    if not loop_model_available():
        return [], "no prediction: exo_cli.control.loop_model (python-control) is not installed"
    return predict(trial, freq_hz, t_s, ctx.extra.get("plant_params")), None


def _fmt(value: Any, digits: int) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{value:.{digits}f}"


@register(
    "bench_bode",
    description="Bench: closed-loop force response (reference to force), magnitude, phase and "
    "coherence, the -3 dB bandwidth marked, the designed loop overlaid",
    needs_trials=True,
)
def bench_bode(ctx: FigureContext) -> Figure:
    """Magnitude (dB) and phase (deg) of H(f) pooled over the chirp and multisine trials, the
    frequencies that count (coherence >= 0.8) solid, the others faint; the coherence below; the
    bandwidth, the -3 dB level and the phase there from the analysis; the predictions dashed."""
    import numpy as np

    from exo_cli.analysis.bench import MIN_COHERENCE, pooled_response

    files = _bench_trials(ctx, ("chirp", "multisine"))
    fr, _ = pooled_response([b for _, b in files])
    if fr is None:
        raise FigureUnavailableError("no chirp or multisine bench trial to draw.")
    block = _bench_block(ctx).get("frequency_response") or {}
    f = fr.freq_hz
    pos = f > 0
    mag = 20 * np.log10(np.abs(fr.h[pos]))
    phase = np.degrees(np.unwrap(np.angle(fr.h[pos])))
    fc = f[pos]
    counted = fr.counted[pos]
    lo = max(float(fc[counted][0]) / 1.5 if counted.any() else float(fc[0]), float(fc[0]))
    hi = float(fc[counted][-1]) * 1.5 if counted.any() else float(fc[-1])
    grid = np.geomspace(lo, hi, 400)
    preds, why = _predictions(ctx, files[0][0], grid, np.linspace(0.0, 1.0, 2))
    level = block.get("low_level_db")
    bw = block.get("bandwidth_hz")
    with publication_style():
        fig, axes = new_figure(
            ctx.extra.get("width") or "single",
            aspect=1.25,
            nrows=3,
            sharex=True,
            gridspec_kw={"height_ratios": [3, 2, 1.2]},
        )
        ax_m, ax_p, ax_c = axes
        faint = np.where(counted, np.nan, mag)
        n_files = len(files)
        ax_m.plot(fc, faint, color=COLORS["grey"], linewidth=0.5, alpha=0.6, label="coherence < 0.8 (not counted)")
        ax_m.plot(
            fc,
            np.where(counted, mag, np.nan),
            color=COLORS["force"],
            linewidth=1.0,
            label=f"measured ({n_files} trial{'s' if n_files != 1 else ''}, {fr.segments} segments)",
        )
        ax_p.plot(fc, np.where(counted, np.nan, phase), color=COLORS["grey"], linewidth=0.5, alpha=0.6)
        ax_p.plot(fc, np.where(counted, phase, np.nan), color=COLORS["force"], linewidth=1.0)
        for pr in preds:
            style = PRED_STYLE.get(pr.source, {})
            ax_m.plot(pr.freq_hz, 20 * np.log10(np.abs(pr.h)), linewidth=1.0, label=pr.label, **style)
            ax_p.plot(pr.freq_hz, np.degrees(np.unwrap(np.angle(pr.h))), linewidth=1.0, **style)
        if level is not None:
            ax_m.axhline(
                level - 3.0,
                color=COLORS["force_ref"],
                linewidth=0.5,
                linestyle="-.",
                label="-3 dB below the low-frequency level",
            )
        if bw is not None:
            for ax in axes:
                ax.axvline(bw, color=COLORS["force_ref"], linewidth=0.6, linestyle="-.")
            ph = block.get("phase_at_bandwidth_deg")
            ax_p.plot([bw], [ph], marker="o", color=COLORS["force_ref"], markersize=3)
        text = (
            f"bandwidth {_fmt(bw, 2)} Hz\nphase there {_fmt(block.get('phase_at_bandwidth_deg'), 1)}°\n"
            f"peak {_fmt(block.get('peak_db'), 2)} dB"
        )
        annotate_box(ax_p, text, loc="lower left")  # the phase plot's lower left is empty
        ax_c.plot(fc, fr.coherence[pos], color=COLORS["force"], linewidth=0.8)
        ax_c.axhline(MIN_COHERENCE, color=COLORS["grey"], linewidth=0.6, linestyle="--")
        ax_c.set_ylim(0.0, 1.05)
        ax_c.set_xscale("log")
        ax_c.set_xlim(lo, hi)
        ax_m.set_ylabel(axis_label("magnitude |F/r|", "dB"))
        ax_p.set_ylabel(axis_label("phase", "deg"))
        ax_c.set_ylabel("coherence")
        ax_c.set_xlabel(axis_label("frequency", "Hz"))
        if counted.any():
            ymin = min(float(np.nanmin(mag[counted])), -20.0)
            ax_m.set_ylim(max(ymin, -40.0) - 12.0, max(float(np.nanmax(mag[counted])), 0.0) + 4.0)
            pmin = float(np.nanmin(phase[counted]))
            ax_p.set_ylim(max(pmin, -360.0) - 15.0, 20.0)
        ax_m.legend(loc="lower left", fontsize=6)
        ax_m.set_title("Force loop, closed loop: reference to force" + (f"\n({why})" if why else ""))
    return fig


@register(
    "bench_steps",
    description="Bench: force step responses, normalised to each step, with the rise, overshoot "
    "and settling figures and the designed loop's step overlaid",
    needs_trials=True,
)
def bench_steps(ctx: FigureContext) -> Figure:
    """Every step of the steps trials, (F - level before) / step size against time since the
    step, up steps and down steps in two shades; the reference step; the 2 % band; the
    predictions dashed; the pooled numbers from the analysis."""
    import numpy as np

    from exo_cli.analysis.bench import find_steps

    files = _bench_trials(ctx, ("steps",))
    if not any(b.steps for _, b in files):
        raise FigureUnavailableError("no steps bench trial to draw.")
    block = _bench_block(ctx).get("steps") or {}
    first_trial = files[0][0]
    rate = float(first_trial.attrs.get("rate_hz", 1000.0) or 1000.0)
    t_pred = np.arange(int(STEP_WINDOW_S * rate) + 1) / rate
    preds, why = _predictions(ctx, first_trial, np.geomspace(0.1, 10.0, 3), t_pred)
    with publication_style():
        fig, ax = new_figure(ctx.extra.get("width") or "single", aspect=0.8)
        seen: set[str] = set()
        for t, _b in files:
            from exo_cli.analysis.report import prepare_trial

            p = prepare_trial(t)
            inside = np.isin(np.asarray(t.signals["cycle"]), p.cycle_ids)
            force = np.asarray(t.signals["force"], dtype=np.float64)
            for st in find_steps(np.asarray(t.signals["force_ref"], dtype=np.float64), inside):
                n = min(st.end - st.start, int(STEP_WINDOW_S * rate) + 1)
                z = (force[st.start - 1 : st.start + n] - st.before_n) / st.size_n
                tt = (np.arange(-1, n)) / rate
                up = st.size_n > 0
                label = "steps up" if up else "steps down"
                ax.plot(
                    tt,
                    z,
                    color=COLORS["force"] if up else COLORS["angle"],
                    linewidth=0.6,
                    alpha=0.7,
                    label=None if label in seen else f"measured, {label}",
                )
                seen.add(label)
        ax.plot(
            [-0.05, 0.0, 0.0, STEP_WINDOW_S],
            [0.0, 0.0, 1.0, 1.0],
            color=COLORS["force_ref"],
            linewidth=0.8,
            label="reference",
        )
        ax.axhspan(0.98, 1.02, color=COLORS["grey"], alpha=0.25, linewidth=0, label="±2 % band")
        for pr in preds:
            ax.plot(pr.t_s, pr.step, linewidth=1.0, label=pr.label, **PRED_STYLE.get(pr.source, {}))
        n = block.get("count", 0)
        text = (
            f"{n} steps (mean ± SD)\n"
            f"rise 10-90 % {_fmt(block.get('rise_time_s_mean'), 3)} ± {_fmt(block.get('rise_time_s_sd'), 3)} s\n"
            f"overshoot {_fmt(block.get('overshoot_pct_mean'), 1)} ± {_fmt(block.get('overshoot_pct_sd'), 1)} %\n"
            f"settling 2 % {_fmt(block.get('settling_time_s_mean'), 3)} ± "
            f"{_fmt(block.get('settling_time_s_sd'), 3)} s\n"
            f"steady-state error {_fmt(block.get('steady_state_error_n_mean'), 2)} ± "
            f"{_fmt(block.get('steady_state_error_n_sd'), 2)} N"
        )
        annotate_box(ax, text, loc="lower right")
        ax.set_xlim(-0.05, STEP_WINDOW_S)
        ax.set_xlabel(axis_label("time since the step", "s"))
        ax.set_ylabel("(force − level before) / step size")
        ax.legend(loc="center right", fontsize=6)
        ax.set_title("Force loop: step response" + (f"\n({why})" if why else ""))
    return fig
