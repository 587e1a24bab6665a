"""``exo study analyze``: the tidy table, per-subject means, group summaries, the statistics
of every outcome named in the study file, the model beside the measurement, report.md,
report.json (``exo-study-analysis/1``) and the figures (design/study.md "Analysis")."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from exo_cli import __version__
from exo_cli.errors import ExoError
from exo_cli.study.folder import StudyState, open_study
from exo_cli.study.outcomes import EMG, EMG_UV, MODEL, TRACKING, select, split_outcome, tidy_table
from exo_cli.study.stats import agreement, outcome_stats, subject_means

SCHEMA = "exo-study-analysis/1"
DEFAULT_OUTCOMES = (
    "emg.mean_pct_mvc",
    "tracking.rmse_n",
    "model.l5s1_compression_peak_n",
    "model.extensor_force_mean_n",
)


@dataclass
class Analysis:
    doc: dict[str, Any]
    table: pd.DataFrame
    means: pd.DataFrame
    out: Path


def _units(table: pd.DataFrame) -> dict[str, str]:
    return {str(k): str(v) for k, v in table.groupby("outcome")["unit"].first().items()}


def _analysis_units(table: pd.DataFrame, outcome: str) -> list[tuple[str, pd.DataFrame]]:
    """An EMG outcome is analysed for every channel and phase unless it names one
    (design/study.md); any other outcome once."""
    family, figure, _, _ = split_outcome(outcome)
    sel = select(table, outcome)
    if family == "emg" and sel.empty and figure in EMG:
        # no MVC recording: the same outcome in uV (emg.md: said so, never silently mixed)
        sel = select(table, outcome.replace(figure, EMG_UV[EMG.index(figure)], 1))
    if family != "emg":
        return [(outcome, sel)]
    units = []
    for (ch, ph), part in sel.groupby(["channel", "phase"], sort=True):
        units.append((f"{sel['outcome'].iloc[0]}@{ch}:{ph}", part))
    return units


def reference_condition(state: StudyState) -> str:
    """The unassisted condition the reductions are taken against: the study's first condition."""
    return state.loaded.study.condition_ids[0]


def model_vs_measured(table: pd.DataFrame, ref: str) -> tuple[pd.DataFrame, str | None]:
    """Per subject and assisted condition: the model's predicted extensor-force reduction (its
    mean over the assisted trial's cycles) and the measured EMG reduction against ``ref``
    (1 - mean EMG assisted / mean EMG unassisted over every channel, whole cycle; %)."""
    emg = table[(table["outcome"].isin(["emg.mean_pct_mvc", "emg.mean_uv"])) & (table["phase"] == "cycle")]
    pred = table[table["outcome"] == "model.predicted_extensor_reduction_pct"]
    if emg.empty or pred.empty:
        return pd.DataFrame(columns=["subject", "condition", "predicted", "measured"]), None
    unit = str(emg["outcome"].iloc[0])
    e = emg.groupby(["subject", "condition"])["value"].mean()
    p = pred.groupby(["subject", "condition"])["value"].mean()
    rows = []
    for (s, c), v in e.items():
        if c == ref or (s, ref) not in e.index or (s, c) not in p.index:
            continue
        u = float(e[(s, ref)])
        rows.append(
            {
                "subject": s,
                "condition": c,
                "predicted": float(p[(s, c)]),
                "measured": 100.0 * (1.0 - float(v) / u) if u > 0 else float("nan"),
            }
        )
    return pd.DataFrame(rows, columns=["subject", "condition", "predicted", "measured"]), unit


def _simulated(state: StudyState) -> bool:
    """Did the study run on the simulated plant (the first complete trial's ``plant``)?"""
    import h5py

    from exo_cli.study.folder import _attr

    for t in state.trials:
        if t.status == "complete":
            try:
                with h5py.File(t.path, "r", locking=False) as f:
                    return bool(_attr(f.attrs.get("plant", "")) == "sim")
            except (OSError, KeyError, TypeError, ValueError, RuntimeError):
                continue  # a damaged file: the tidy table has said so already
    return False


def analyze_study(root: Path, out: Path, *, figures: bool = True) -> Analysis:
    from exo_cli.study.stats import require_study_extra

    require_study_extra("exo study analyze")
    state = open_study(root)
    if out.exists() and any(out.iterdir()):
        raise ExoError(f"{out}: the results folder exists and is not empty; give a new folder to --out.", exit_code=1)
    table, notes = tidy_table(state)
    if table.empty:
        raise ExoError(f"{root}: no complete trial to analyse yet (exo study status).", exit_code=2)
    conditions = state.loaded.study.condition_ids
    outcomes = list(state.loaded.study.outcomes) or list(DEFAULT_OUTCOMES)
    results = []
    all_means = []
    for outcome in outcomes:
        units = _analysis_units(table, outcome)
        if not units:
            notes.append(f"{outcome}: no values in the trial files (no EMG stream?)")
        for name, rows in units:
            means = subject_means(rows)
            means.insert(0, "outcome", name)
            all_means.append(means)
            st = outcome_stats(means[["subject", "condition", "value"]], conditions)
            results.append({"outcome": name, "unit": str(rows["unit"].iloc[0]), **st})
    means_df = pd.concat(all_means, ignore_index=True) if all_means else pd.DataFrame()
    ref = reference_condition(state)
    mvm, emg_name = model_vs_measured(table, ref)
    agree = agreement(mvm) if not mvm.empty else None
    if agree is not None and _simulated(state):
        notes.append(
            "the simulated subjects' EMG is drawn from the same extensor-force model (design/emg.md) that "
            "predicts the reduction: on the simulated plant their agreement tests the pipeline, not the model"
        )
    doc = {
        "schema": SCHEMA,
        "software_version": __version__,
        "study": state.loaded.study.name,
        "study_sha256": state.loaded.sha256,
        "folder": str(root),
        "conditions": conditions,
        "reference_condition": ref,
        "subjects": sorted(table["subject"].unique().tolist()),
        "files": int(table["file"].nunique()),
        "outcomes": results,
        "model_vs_measured": {
            "emg_outcome": emg_name,
            "reference": ref,
            "rows": mvm.to_dict(orient="records"),
            "agreement": agree,
        },
        "notes": notes,
    }
    out.mkdir(parents=True, exist_ok=True)
    table.to_parquet(out / "tidy.parquet", index=False)
    table.to_csv(out / "tidy.csv", index=False)
    means_df.to_csv(out / "subject_means.csv", index=False)
    (out / "report.json").write_text(json.dumps(_clean(doc), indent=2) + "\n", encoding="utf-8")
    an = Analysis(doc=doc, table=table, means=means_df, out=out)
    if figures:
        from exo_cli.study.figures import draw_all

        doc["figures"] = draw_all(an, state)
        (out / "report.json").write_text(json.dumps(_clean(doc), indent=2) + "\n", encoding="utf-8")
    (out / "report.md").write_text(report_md(doc), encoding="utf-8")
    return an


def _clean(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def _n(x: Any, digits: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        if x != 0 and (abs(x) < 1e-3 or abs(x) >= 1e5):
            return f"{x:.2e}"
        return f"{x:.{digits}g}" if abs(x) < 1 else f"{x:.{digits + 1}g}"
    return str(x)


def stats_table(doc: dict[str, Any]) -> list[str]:
    """The statistics table (markdown): per outcome, the omnibus test and each pair."""
    lines = [
        "| outcome | method | test | p (used) | effect | pair | t | p Holm | g_av [95 % CI] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in doc["outcomes"]:
        head, p, eff = "-", "-", "-"
        if "anova" in r:
            a = r["anova"]
            head = f"F({_n(a['df1'])}, {_n(a['df2'])}) = {_n(a['F'])}"
            p = f"{_n(a['p'])} ({a['p_used']})"
            eff = f"ng2 = {_n(a['ng2'])}"
        elif "mixed_model" in r:
            m = r["mixed_model"]
            head, p = f"Wald chi2 = {_n(m['wald_chi2'])}", _n(m["p"])
        pairs = r.get("pairwise") or [None]
        for i, q in enumerate(pairs):
            first = i == 0
            cells = [
                r["outcome"] if first else "",
                r["method"] if first else "",
                head if first else "",
                p if first else "",
                eff if first else "",
            ]
            if q is None:
                cells += ["-", "-", "-", "-"]
            else:
                ci = q["g_ci95"]
                cells += [
                    f"{q['a']} vs {q['b']}",
                    _n(q["t"]),
                    _n(q["p_holm"]),
                    f"{_n(q['hedges_g_av'])} [{_n(ci[0])}, {_n(ci[1])}]",
                ]
            lines.append("| " + " | ".join(cells) + " |")
    return lines


def report_md(doc: dict[str, Any]) -> str:
    out = [f"# Study {doc['study']}: analysis", ""]
    out.append(
        f"{len(doc['subjects'])} subjects ({', '.join(doc['subjects'])}), conditions "
        f"{', '.join(doc['conditions'])}; {doc['files']} trial files; exo-cli {doc['software_version']}."
    )
    out += ["", "## Group means per condition (mean of the per-subject means, SD, 95 % CI)", ""]
    out += ["| outcome | unit | condition | n | mean | SD | 95 % CI |", "|---|---|---|---|---|---|---|"]
    for r in doc["outcomes"]:
        for s in r["summary"]:
            out.append(
                f"| {r['outcome']} | {r['unit']} | {s['condition']} | {s['n']} | {_n(s['mean'])} | "
                f"{_n(s['sd'])} | [{_n(s['ci95'][0])}, {_n(s['ci95'][1])}] |"
            )
    out += ["", "## Statistics", ""]
    out += [
        "Three or more conditions with every subject: one-way repeated-measures ANOVA (pingouin.rm_anova; "
        "the Greenhouse-Geisser p is used when Mauchly's test rejects sphericity at 0.05; ng2 generalised eta "
        "squared), then paired t-tests with Holm's correction and Hedges' g_av with its 95 % CI. A subject "
        "missing a condition: a linear mixed model (statsmodels mixedlm). The method column says which.",
        "",
    ]
    out += stats_table(doc)
    mvm = doc["model_vs_measured"]
    out += ["", "## The model beside the measurement", ""]
    if mvm["agreement"] is None:
        out.append("No EMG outcome in the files (or no reference condition): nothing to compare.")
    else:
        out.append(
            f"Reductions against `{mvm['reference']}`, in %: predicted = 1 - mean F_e assisted / mean F_e "
            f"unassisted (the corrected eq. 9 on the recorded angle and force); measured = 1 - "
            f"{mvm['emg_outcome']} assisted / unassisted (all channels, whole cycle)."
        )
        out += ["", "| subject | condition | predicted % | measured % |", "|---|---|---|---|"]
        for r in mvm["rows"]:
            out.append(f"| {r['subject']} | {r['condition']} | {_n(r['predicted'])} | {_n(r['measured'])} |")
        ag = mvm["agreement"]
        ba = ag.get("bland_altman")
        if ba:
            out.append(
                f"\nBland-Altman (measured - predicted): bias {_n(ba['bias'])} %, limits of agreement "
                f"[{_n(ba['loa'][0])}, {_n(ba['loa'][1])}] % ({ag['pairs']} pairs)."
            )
        rc = ag.get("rm_corr")
        if rc:
            out.append(
                f"Repeated-measures correlation (pingouin.rm_corr): r = {_n(rc['r'])}, df {_n(rc['df'])}, "
                f"p = {_n(rc['p'])}, 95 % CI [{_n(rc['ci95'][0])}, {_n(rc['ci95'][1])}]."
            )
        elif ag.get("rm_corr_note"):
            out.append(f"Repeated-measures correlation: {ag['rm_corr_note']}.")
    if doc.get("figures"):
        out += ["", "## Figures", ""] + [f"- `{f}`" for f in doc["figures"]]
    if doc["notes"]:
        out += ["", "## Notes", ""] + [f"- {n}" for n in doc["notes"]]
    return "\n".join(out) + "\n"


__all__ = ["MODEL", "TRACKING", "Analysis", "analyze_study", "report_md"]
