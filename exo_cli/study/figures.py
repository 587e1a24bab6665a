"""The study's figures (design/study.md "Analysis"): per outcome the conditions' means with
their 95 % CI and one thin line per subject; per EMG channel the envelope ensemble per
condition (each cycle resampled to 0-100 %, as Fig. 13); predicted against measured reduction."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from exo_cli.errors import ExoError

if TYPE_CHECKING:
    from exo_cli.study.analysis import Analysis
    from exo_cli.study.folder import StudyState


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)


def means_figure(result: dict[str, Any], means: Any, conditions: list[str], path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.5, 3.4))
    x = np.arange(len(conditions))
    wide = means.pivot(index="subject", columns="condition", values="value").reindex(columns=conditions)
    for _, row in wide.iterrows():
        ax.plot(x, row.to_numpy(dtype=float), color="0.6", lw=0.7, alpha=0.8)
    summ = {s["condition"]: s for s in result["summary"]}
    m = np.array([summ.get(c, {}).get("mean") or np.nan for c in conditions], dtype=float)
    lo = np.array([(summ.get(c, {}).get("ci95") or [np.nan, np.nan])[0] or np.nan for c in conditions], dtype=float)
    hi = np.array([(summ.get(c, {}).get("ci95") or [np.nan, np.nan])[1] or np.nan for c in conditions], dtype=float)
    ax.errorbar(x, m, yerr=[m - lo, hi - m], fmt="o-", color="C0", lw=2, capsize=4, label="mean, 95 % CI")
    ax.set_xticks(x, conditions)
    ax.set_ylabel(f"{result['outcome'].split('@')[0]} ({result['unit']})")
    ax.set_title(result["outcome"], fontsize=8)
    ax.legend(fontsize=7, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def envelope_figure(state: StudyState, path: Path) -> bool:
    """Mean envelope over subjects and cycles per condition, one panel per channel (%MVC when
    each subject's MVC trial is there, else uV)."""
    try:
        from exo_cli.emg.report import load_recording, mvc_reference
    except ImportError:
        return False
    conditions = state.loaded.study.condition_ids
    complete = [t for t in state.trials if t.status == "complete"]
    curves: dict[str, dict[str, list[np.ndarray]]] = {}
    unit = "%MVC"
    labels: tuple[str, ...] = ()
    grid = np.linspace(0.0, 1.0, 101)
    for t in complete:
        if t.condition == "mvc":
            continue
        mvc = [m.path for m in complete if m.condition == "mvc" and m.subject == t.subject and m.session == t.session]
        try:
            rec = load_recording(t.path)
            if rec is None:
                continue
            env = rec.env
            if mvc:
                ref = mvc_reference(mvc, t.subject, rec.labels)
                env = 100.0 * env / np.array([ref.reference_v[x] for x in rec.labels])
            else:
                env, unit = env * 1e6, "uV"
        except ExoError:
            continue  # a damaged file: left out of the tidy table too, and named in its notes
        labels = rec.labels
        for k in np.unique(rec.cycle[rec.cycle >= 0]):
            seg = env[rec.cycle == k]
            if seg.shape[0] < 10:
                continue
            u = np.linspace(0.0, 1.0, seg.shape[0])
            res = np.stack([np.interp(grid, u, seg[:, c]) for c in range(seg.shape[1])], axis=1)
            for c, label in enumerate(labels):
                curves.setdefault(label, {}).setdefault(t.condition, []).append(res[:, c])
    if not curves:
        return False
    plt = _plt()
    n = len(labels)
    cols = min(2, n)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.8 * rows), squeeze=False, sharex=True)
    for i, label in enumerate(labels):
        ax = axes[i // cols][i % cols]
        for j, cond in enumerate(conditions):
            got = curves.get(label, {}).get(cond)
            if not got:
                continue
            a = np.array(got)
            mean, sd = a.mean(axis=0), a.std(axis=0)
            ax.plot(grid * 100, mean, color=f"C{j}", label=cond)
            ax.fill_between(grid * 100, mean - sd, mean + sd, color=f"C{j}", alpha=0.15, lw=0)
        ax.set_title(label, fontsize=9)
        ax.set_ylabel(f"envelope ({unit})")
    for ax in axes[-1]:
        ax.set_xlabel("cycle (%)")
    axes[0][0].legend(fontsize=7, frameon=False)
    for k in range(n, rows * cols):
        axes[k // cols][k % cols].axis("off")
    fig.suptitle("EMG envelope per condition: mean +- SD over subjects' cycles", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def agreement_figure(doc: dict[str, Any], path: Path) -> bool:
    rows = doc["model_vs_measured"]["rows"]
    if not rows:
        return False
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.0, 3.8))
    conds = sorted({r["condition"] for r in rows})
    by_subject: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by_subject.setdefault(r["subject"], []).append(r)
    for rs in by_subject.values():
        rs = sorted(rs, key=lambda r: r["predicted"])
        ax.plot([r["predicted"] for r in rs], [r["measured"] for r in rs], color="0.7", lw=0.6)
    for j, c in enumerate(conds):
        pts = [r for r in rows if r["condition"] == c]
        ax.scatter([r["predicted"] for r in pts], [r["measured"] for r in pts], color=f"C{j + 1}", label=c, s=18)
    allv = [v for r in rows for v in (r["predicted"], r["measured"]) if v is not None and np.isfinite(v)]
    if allv:
        lo, hi = min([*allv, 0.0]), max(allv)
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8, label="identity")
    ax.set_xlabel("predicted extensor-force reduction (%)")
    ax.set_ylabel("measured EMG reduction (%)")
    ag = doc["model_vs_measured"]["agreement"] or {}
    rc = ag.get("rm_corr")
    ba = ag.get("bland_altman")
    title = []
    if rc:
        title.append(f"rm r = {rc['r']:.2f}")
    if ba:
        title.append(f"bias {ba['bias']:.1f} %, LoA [{ba['loa'][0]:.1f}, {ba['loa'][1]:.1f}]")
    ax.set_title("; ".join(title), fontsize=8)
    ax.legend(fontsize=7, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def draw_all(an: Analysis, state: StudyState) -> list[str]:
    figdir = an.out / "figures"
    figdir.mkdir(exist_ok=True)
    made: list[str] = []
    conditions = an.doc["conditions"]
    for r in an.doc["outcomes"]:
        name = r["outcome"]
        # EMG: the whole-cycle phase of each channel (the flexion and extension panels are in the table)
        if name.startswith("emg.") and not name.endswith(":cycle"):
            continue
        m = an.means[an.means["outcome"] == name]
        if m.empty:
            continue
        p = figdir / f"means_{_safe(name)}.png"
        means_figure(r, m, conditions, p)
        made.append(str(p.relative_to(an.out)))
    p = figdir / "emg_envelopes.png"
    if envelope_figure(state, p):
        made.append(str(p.relative_to(an.out)))
    p = figdir / "predicted_vs_measured.png"
    if agreement_figure(an.doc, p):
        made.append(str(p.relative_to(an.out)))
    return made
