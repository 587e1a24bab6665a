"""Digital-twin figures: a recorded trial against its replay on the twin (``exo replay``).

``replay_cycle``: recorded and replayed force, motor current and tracking error over one
held-out cycle; ``replay_fig11``: the Fig. 11 loop (motor current against force) of both,
overlaid. Both draw from a pair of trials, a recording and a file whose root attribute
``replay_of`` names it (``exo plot-figures REC.h5 REPLAY.h5``), or from ``exo replay --figures``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from exo_cli.figures.registry import FigureContext, register
from exo_cli.figures.style import axis_label, new_figure, publication_style
from exo_cli.figures.trial_figs import FigureUnavailableError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from exo_cli.twin.replay import ReplayResult

Signals = Mapping[str, np.ndarray]
REC_COLOR, TWIN_COLOR = "#333333", "#d95f02"


def _pair(ctx: FigureContext) -> tuple[Signals, Signals, list[int]]:
    """(recorded, replayed, cycles) from the context: ``extra`` (exo replay) or two trials."""
    if "recorded" in ctx.extra:
        return ctx.extra["recorded"], ctx.extra["replayed"], list(ctx.extra.get("cycles", []))
    replays = [t for t in ctx.trials if "replay_of" in t.attrs]
    for r in replays:
        name = str(r.attrs["replay_of"]).split(" sha256:")[0]
        for t in ctx.trials:
            if t is not r and t.path.name == name:
                cyc = sorted(int(c) for c in np.unique(t.signals["cycle"]) if c >= 0)
                return t.signals, r.signals, cyc
    raise FigureUnavailableError("it needs a recorded trial and its replay (a file whose replay_of names it).")


def _cycle_slice(sig: Signals, cycle: int) -> np.ndarray:
    return np.flatnonzero(np.asarray(sig["cycle"]) == cycle)


@register(
    "replay_cycle",
    description="Digital twin: recorded against replayed force, motor current and tracking error over one cycle",
    needs_trials=True,
)
def replay_cycle(ctx: FigureContext) -> Figure:
    rec, rep, cycles = _pair(ctx)
    cycle = cycles[0] if cycles else 0
    idx = _cycle_slice(rec, cycle)
    t = np.asarray(rec["time"])[idx] - float(np.asarray(rec["time"])[idx[0]])
    n_rep = len(rep["time"])
    idx_r = idx[idx < n_rep]
    with publication_style():
        fig, axes = new_figure("single", aspect=1.25, nrows=3, sharex=True, squeeze=False)
        from exo_cli.twin.replay import signal_of

        def get_force(s: Signals, i: np.ndarray) -> np.ndarray:
            return np.asarray(signal_of(s, "force")[i])

        def get_current(s: Signals, i: np.ndarray) -> np.ndarray:
            return np.asarray(signal_of(s, "motor_current")[i])

        def get_error(s: Signals, i: np.ndarray) -> np.ndarray:
            return np.asarray(signal_of(s, "tracking_error")[i])

        rows = (
            ("cable force", "N", get_force),
            ("motor current", "A", get_current),
            ("tracking error F - F_r", "N", get_error),
        )
        for ax, (what, unit, get) in zip(axes[:, 0], rows, strict=True):
            ax.plot(t, get(rec, idx), color=REC_COLOR, linewidth=0.6, label="recorded")
            ax.plot(
                t[: idx_r.size],
                get(rep, idx_r),
                color=TWIN_COLOR,
                linewidth=0.6,
                alpha=0.85,
                label="replayed on the twin",
            )
            ax.set_ylabel(axis_label(what, unit))
        axes[0, 0].legend(loc="lower center", fontsize="x-small")
        title = f"cycle {cycle}: recording against its replay"
        if "fit" in ctx.extra:
            fit = ctx.extra["fit"]
            title += "\nfit % (held out): " + ", ".join(f"{k.split('_')[-1]} {v:.0f}" for k, v in fit.items())
        axes[0, 0].set_title(title, fontsize="small")
        axes[-1, 0].set_xlabel(axis_label("time in the cycle", "s"))
    return fig


@register(
    "replay_fig11",
    description="Digital twin: the Fig. 11 loop (motor current against force), recorded and replayed overlaid",
    needs_trials=True,
)
def replay_fig11(ctx: FigureContext) -> Figure:
    rec, rep, cycles = _pair(ctx)
    with publication_style():
        fig, axes = new_figure("single", aspect=0.8, squeeze=False)
        ax = axes[0, 0]
        for sig, color, label in ((rec, REC_COLOR, "recorded"), (rep, TWIN_COLOR, "replayed on the twin")):
            cyc = np.asarray(sig["cycle"])
            m = np.isin(cyc, cycles) if cycles else cyc >= 0
            f = np.asarray(sig["force"])[m][::5]
            i = np.asarray(sig["motor_current"])[m][::5]
            ax.plot(
                f,
                i,
                linestyle="none",
                marker=".",
                markersize=0.9,
                markeredgewidth=0,
                alpha=0.35,
                color=color,
                rasterized=True,
            )
            # branch means per 10 N bin, by the sign of the force's slope
            from scipy.signal import savgol_filter

            ff = np.asarray(sig["force"])
            slope = savgol_filter(ff, 201, 2, deriv=1)[m]
            bins = np.arange(0.0, max(float(np.nanmax(ff[m])), 20.0) + 10.0, 10.0)
            for sign, style in ((1, "-"), (-1, "--")):
                sel = np.sign(slope) == sign
                k = np.digitize(np.asarray(sig["force"])[m][sel], bins)
                cur = np.asarray(sig["motor_current"])[m][sel]
                means = [float(np.mean(cur[k == j])) if np.sum(k == j) > 20 else np.nan for j in range(1, bins.size)]
                ax.plot(
                    0.5 * (bins[1:] + bins[:-1]),
                    means,
                    style,
                    color=color,
                    linewidth=1.0,
                    label=f"{label}, {'loading' if sign > 0 else 'unloading'}",
                )
        ax.set_xlabel(axis_label("cable force", "N"))
        ax.set_ylabel(axis_label("motor current", "A"))
        ax.set_xlim(left=0.0)
        ax.legend(loc="upper left", fontsize="x-small")
        ax.set_title("Fig. 11 loop: recording and twin" + (f" (cycles {cycles[0]}-{cycles[-1]})" if cycles else ""))
    return fig


def draw_replay_figures(result: ReplayResult, out_dir: str | Path, *, force: bool = False) -> list[Path]:
    """The two figures of ``exo replay --figures``, as PNG files beside the replay."""
    from exo_cli.errors import OutputExistsError
    from exo_cli.figures.output import save_figure

    ctx = FigureContext(
        extra={"recorded": result.recorded, "replayed": result.replayed, "cycles": result.cycles, "fit": result.twin}
    )
    out = []
    for name, func in (("replay_cycle", replay_cycle), ("replay_fig11", replay_fig11)):
        path = Path(out_dir) / f"{result.path.stem}_{name}.png"
        if path.exists() and not force:
            raise OutputExistsError(f"{path}: exists; not overwritten (pass --force to replace it).")
        fig = func(ctx)
        save_figure(fig, path, "png")  # through a temporary file: never a half-written figure
        import matplotlib.pyplot as plt

        plt.close(fig)
        out.append(path)
    return out
