"""EMG figures (design/emg.md): the envelope ensemble per channel, mean +- SD over cycles on
0-100 % of the cycle as Fig. 13 draws the force, and the raw EMG with its envelope over one
cycle. Drawn from the trial files given that carry an EMG stream (``/streams``), normalised by
the MVC files beside them when there are (exo_cli.emg.report's "beside"), else in uV."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from exo_cli.figures.registry import FigureContext, register
from exo_cli.figures.style import COLORS, axis_label, new_figure, publication_style
from exo_cli.figures.trial_figs import FigureUnavailableError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

N_POINTS = 101
PHASE_COLOR = {"flexion": "#D55E00", "extension": "#0072B2"}


def _recordings(ctx: FigureContext) -> list[tuple[Any, list[int], Any]]:
    """(recording, complete cycle ids, MVC reference or None) of the trials with EMG, all of the
    first such trial's subject (EMG is pooled only within one subject)."""
    from exo_cli.emg.report import load_recording, mvc_beside, mvc_reference

    cycles: dict[str, list[int]] = {}
    for c in (ctx.analysis or {}).get("cycles", []):
        cycles.setdefault(c["path"], []).append(int(c["cycle"]))
    out = []
    subject = None
    for trial in ctx.trials:
        rec = load_recording(trial.path)
        if rec is None or not cycles.get(str(trial.path)):
            continue
        s = str(rec.attrs.get("subject", ""))
        subject = subject or s
        if s != subject:
            continue
        beside = mvc_beside(trial.path)
        ref = mvc_reference(beside, s, rec.labels) if beside else None
        out.append((rec, cycles[str(trial.path)], ref))
    if not out:
        raise FigureUnavailableError("no trial with an EMG stream (/streams) and complete cycles")
    units = {ref is None for _, _, ref in out}
    if len(units) > 1:
        out = [o for o in out if o[2] is not None]  # never mix %MVC and uV
    return out


def _scaled(rec: Any, ref: Any) -> tuple[np.ndarray, str]:
    if ref is None:
        return rec.env * 1e6, "uV"
    return 100.0 * rec.env / np.array([ref.reference_v[x] for x in rec.labels]), "%MVC"


def _resample(rec: Any, env: np.ndarray, cycle_ids: list[int]) -> np.ndarray:
    """(cycles, N_POINTS, C): each cycle's envelope on 0-100 % of its duration."""
    t = rec.stream.time
    grid = np.linspace(0.0, 1.0, N_POINTS)
    rows = []
    for k in cycle_ids:
        m = np.flatnonzero(rec.cycle == k)
        if m.size < 2:
            continue
        x = (t[m] - t[m[0]]) / (t[m[-1]] - t[m[0]])
        rows.append(np.stack([np.interp(grid, x, env[m, c]) for c in range(env.shape[1])], axis=1))
    return np.asarray(rows)


def _grid(n: int) -> tuple[int, int]:
    return (1, n) if n <= 2 else (int(np.ceil(n / 2)), 2)


@register(
    "emg_ensemble",
    description="EMG: envelope per channel, mean ± SD over cycles on 0-100 % of the cycle "
    "(like Fig. 13), in %MVC with an MVC file beside the trials, else uV",
    needs_trials=True,
)
def emg_ensemble(ctx: FigureContext) -> Figure:
    recs = _recordings(ctx)
    labels = recs[0][0].labels
    stacks, unit = [], "uV"
    for rec, ids, ref in recs:
        env, unit = _scaled(rec, ref)
        cols = [rec.labels.index(x) for x in labels if x in rec.labels]
        if len(cols) == len(labels):
            stacks.append(_resample(rec, env[:, cols], ids))
    ens = np.concatenate(stacks, axis=0)
    pct = np.linspace(0.0, 100.0, N_POINTS)
    mean = ens.mean(axis=0)
    sd = ens.std(axis=0, ddof=1) if ens.shape[0] > 1 else np.zeros_like(mean)
    nrows, ncols = _grid(len(labels))
    meta = recs[0][0].stream.meta
    with publication_style():
        fig, axes = new_figure("double", aspect=0.3 * nrows + 0.15, nrows=nrows, ncols=ncols, sharex=True, sharey=True)
        flat = np.atleast_1d(axes).ravel()
        for c, label in enumerate(labels):
            ax = flat[c]
            ax.plot(pct, mean[:, c], color=COLORS["force"], linewidth=1.4, label="mean")
            ax.fill_between(
                pct,
                mean[:, c] - sd[:, c],
                mean[:, c] + sd[:, c],
                color=COLORS["force"],
                alpha=0.22,
                linewidth=0,
                label="± 1 SD",
            )
            where = ""
            if meta.muscles is not None and meta.sides is not None and meta.levels is not None:
                where = f": {meta.muscles[c]}, {meta.levels[c]}, {meta.sides[c]}"
            ax.set_title(f"{label}{where}", fontsize="small")
            ax.set_xlim(0, 100)
            ax.set_ylim(bottom=0)
            if c % ncols == 0:
                ax.set_ylabel(axis_label("EMG envelope", unit))
            if c >= len(labels) - ncols:
                ax.set_xlabel(axis_label("stoop cycle", "%"))
        for ax in flat[len(labels) :]:
            ax.set_visible(False)
        flat[0].legend(loc="upper right", fontsize="small")
        subject = recs[0][0].attrs.get("subject", "")
        fig.suptitle(
            f"EMG envelope (30-450 Hz band-pass, rectified, 6 Hz low-pass), subject {subject}, "
            f"{ens.shape[0]} cycles of {len(recs)} file(s)",
            fontsize="small",
        )
    return fig


@register(
    "emg_cycle",
    description="EMG: the raw signal and its envelope per channel over one cycle (the middle "
    "complete cycle of the first trial with EMG), flexion and extension marked",
    needs_trials=True,
)
def emg_cycle(ctx: FigureContext) -> Figure:
    rec, ids, ref = _recordings(ctx)[0]
    k = ids[len(ids) // 2]
    m = np.flatnonzero(rec.cycle == k)
    t = rec.stream.time[m] - rec.stream.time[m[0]]
    raw = np.asarray(rec.stream.data[m], dtype=float) * 1e3
    env = rec.env[m] * 1e3
    ext = np.flatnonzero(rec.phase[m] == 1)
    t_ext = float(t[ext[0]]) if ext.size else None
    labels = rec.labels
    with publication_style():
        fig, axes = new_figure("double", aspect=0.16 * len(labels) + 0.1, nrows=len(labels), sharex=True)
        flat = np.atleast_1d(axes).ravel()
        for c, label in enumerate(labels):
            ax = flat[c]
            ax.plot(t, raw[:, c], color=COLORS["grey"], linewidth=0.3, label="raw")
            ax.plot(t, env[:, c], color=COLORS["fit"], linewidth=1.3, label="envelope")
            if t_ext is not None:
                ax.axvline(t_ext, color="black", linewidth=0.6, linestyle=":")
            lim = float(np.percentile(np.abs(raw[:, c]), 99.9)) * 1.1 or 1.0
            ax.set_ylim(-lim, lim)
            note = ""
            if ref is not None:
                pct = 100.0 * rec.env[m, c] / ref.reference_v[label]
                note = f" (mean {pct.mean():.1f} %MVC)"
            ax.set_ylabel(axis_label(label, "mV"), fontsize="small")
            ax.text(0.01, 0.92, f"{label}{note}", transform=ax.transAxes, fontsize="small", va="top")
        flat[-1].legend(loc="lower right", fontsize="small", ncol=2)
        if t_ext is not None:
            flat[0].text(t_ext / 2, flat[0].get_ylim()[1] * 0.98, "flexion", ha="center", va="top", fontsize="small")
            flat[0].text(
                (t_ext + t[-1]) / 2, flat[0].get_ylim()[1] * 0.98, "extension", ha="center", va="top", fontsize="small"
            )
        flat[-1].set_xlabel(axis_label("time in the cycle", "s"))
        fig.suptitle(f"Raw EMG and envelope, cycle {k} of {rec.path.split('/')[-1]}", fontsize="small")
    return fig
