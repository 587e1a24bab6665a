"""``exo study power``: subjects needed, or the smallest effect detectable (alpha 0.05, power
0.8 unless told), for the one-way repeated-measures ANOVA (``pingouin.power_rm_anova``: partial
eta squared, m conditions, the correlation among the repeated measures and the sphericity
epsilon; G*Power's convention, Faul et al. 2007) and the paired t-test (``pingouin.power_ttest``,
``contrast="paired"``: Cohen's d_z, the mean difference over the SD of the differences).
From a pilot study folder the observed effect sizes are used: partial eta squared
(``pingouin.rm_anova(effsize="np2")``), the mean correlation between conditions, the
Greenhouse-Geisser epsilon, and for the smallest pairwise difference its d_z."""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from exo_cli.errors import ConfigError

ALPHA, POWER = 0.05, 0.8


def _ceil(x: Any) -> int | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return math.ceil(v) if math.isfinite(v) else None


MIN_SUBJECTS = 3


def _n_rm(eta: float, m: int, power: float, alpha: float, corr: float, eps: float) -> int | None:
    """Subjects for the rm-ANOVA; pingouin's root search fails for very large effects, where the
    power at :data:`MIN_SUBJECTS` already suffices: that minimum then."""
    import pingouin as pg

    n = _ceil(pg.power_rm_anova(eta_squared=eta, m=m, power=power, alpha=alpha, corr=corr, epsilon=eps))
    if (
        n is None
        and pg.power_rm_anova(eta_squared=eta, m=m, n=MIN_SUBJECTS, alpha=alpha, corr=corr, epsilon=eps) >= power
    ):
        return MIN_SUBJECTS
    return n


def _n_t(dz: float, power: float, alpha: float) -> int | None:
    import pingouin as pg

    n = _ceil(pg.power_ttest(d=abs(dz), power=power, alpha=alpha, contrast="paired"))
    if n is None and pg.power_ttest(d=abs(dz), n=MIN_SUBJECTS, alpha=alpha, contrast="paired") >= power:
        return MIN_SUBJECTS
    return n


def needed(
    *,
    conditions: int,
    eta_squared: float | None = None,
    d: float | None = None,
    subjects: int | None = None,
    corr: float = 0.5,
    epsilon: float = 1.0,
    alpha: float = ALPHA,
    power: float = POWER,
) -> dict[str, Any]:
    """Subjects needed for the given effect(s), or with ``subjects`` the smallest detectable."""
    from exo_cli.study.stats import require_study_extra

    require_study_extra("exo study power")
    import pingouin as pg

    if conditions < 2:
        raise ConfigError("--conditions must be at least 2.")
    if not 0 < alpha < 1 or not 0 < power < 1:
        raise ConfigError("--alpha and --power must lie between 0 and 1.")
    if not -1 < corr < 1:
        raise ConfigError("--corr must lie between -1 and 1.")
    if not 1 / (conditions - 1) <= epsilon <= 1:
        raise ConfigError(f"--epsilon must lie between 1/(m - 1) = {1 / (conditions - 1):.3g} and 1.")
    out: dict[str, Any] = {"alpha": alpha, "power": power, "conditions": conditions, "corr": corr, "epsilon": epsilon}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if conditions >= 3:
            if eta_squared is not None:
                if not 0 < eta_squared < 1:
                    raise ConfigError("--eta-squared must lie between 0 and 1.")
                n = _n_rm(eta_squared, conditions, power, alpha, corr, epsilon)
                out["rm_anova"] = {"eta_squared_partial": eta_squared, "subjects_needed": n}
            elif subjects is not None:
                e = pg.power_rm_anova(m=conditions, n=subjects, power=power, alpha=alpha, corr=corr, epsilon=epsilon)
                out["rm_anova"] = {"subjects": subjects, "smallest_eta_squared_partial": float(e)}
        if d is not None:
            if d == 0:
                raise ConfigError("--d must not be 0.")
            out["paired_t"] = {"d_z": d, "subjects_needed": _n_t(d, power, alpha)}
        elif subjects is not None:
            dz = pg.power_ttest(n=subjects, power=power, alpha=alpha, contrast="paired")
            out["paired_t"] = {"subjects": subjects, "smallest_d_z": float(dz)}
    if "rm_anova" not in out and "paired_t" not in out:
        raise ConfigError("give an effect (--eta-squared, --d), --subjects, or --pilot STUDY_DIR.")
    return out


def pilot_effects(root: Path, *, alpha: float = ALPHA, power: float = POWER) -> list[dict[str, Any]]:
    """Per outcome of a pilot study folder: its observed effect sizes and the subjects each needs."""
    import pingouin as pg

    from exo_cli.study.analysis import DEFAULT_OUTCOMES, _analysis_units
    from exo_cli.study.folder import open_study
    from exo_cli.study.outcomes import tidy_table
    from exo_cli.study.stats import subject_means

    state = open_study(root)
    table, _ = tidy_table(state)
    if table.empty:
        raise ConfigError(f"{root}: the pilot has no complete trial yet.")
    conditions = state.loaded.study.condition_ids
    out = []
    for outcome in list(state.loaded.study.outcomes) or list(DEFAULT_OUTCOMES):
        for name, rows in _analysis_units(table, outcome):
            means = subject_means(rows)
            wide = (
                means.pivot(index="subject", columns="condition", values="value").reindex(columns=conditions).dropna()
            )
            m = wide.shape[1]
            item: dict[str, Any] = {"outcome": name, "pilot_subjects": int(wide.shape[0]), "conditions": m}
            if wide.shape[0] < 3 or m < 2:
                item["note"] = "needs at least 3 complete subjects and 2 conditions"
                out.append(item)
                continue
            long = wide.reset_index().melt(id_vars="subject", var_name="condition", value_name="value")
            corr = wide.corr().to_numpy()
            r = float(np.nanmean(corr[np.triu_indices(m, 1)]))
            r = min(max(r, -0.99), 0.99)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                if m >= 3:
                    aov = pg.rm_anova(
                        data=long, dv="value", within="condition", subject="subject", effsize="np2", correction=True
                    )
                    np2 = float(aov["np2"].iloc[0])
                    eps = float(aov["eps"].iloc[0]) if "eps" in aov else 1.0
                    eps = min(max(eps, 1 / (m - 1)), 1.0)
                    item["rm_anova"] = {"eta_squared_partial": np2, "corr": r, "epsilon": eps}
                    if 0 < np2 < 1:
                        item["rm_anova"]["subjects_needed"] = _n_rm(np2, m, power, alpha, r, eps)
                diffs = {
                    (a, b): (wide[a] - wide[b]).to_numpy()
                    for i, a in enumerate(conditions)
                    for b in conditions[i + 1 :]
                }
                (a, b), dd = min(diffs.items(), key=lambda kv: abs(kv[1].mean()))
                dz = float(dd.mean() / dd.std(ddof=1)) if dd.std(ddof=1) > 0 else float("inf")
                item["smallest_pair"] = {
                    "a": a,
                    "b": b,
                    "d_z": dz,
                    "subjects_needed": _n_t(dz, power, alpha) if math.isfinite(dz) and dz != 0 else MIN_SUBJECTS,
                }
            out.append(item)
    return out


def _cell(v: Any) -> str:
    return "-" if v is None else (f"{v:.3g}" if isinstance(v, float) else str(v))


def power_text(doc: dict[str, Any] | list[dict[str, Any]]) -> str:
    if isinstance(doc, list):
        lines = ["outcome | pilot n | partial eta^2 | corr | eps | n (rm-ANOVA) | smallest pair d_z | n (paired t)"]
        for it in doc:
            a = it.get("rm_anova", {})
            p = it.get("smallest_pair", {})
            lines.append(
                " | ".join(
                    [
                        it["outcome"],
                        str(it["pilot_subjects"]),
                        _cell(a.get("eta_squared_partial")),
                        _cell(a.get("corr")),
                        _cell(a.get("epsilon")),
                        _cell(a.get("subjects_needed")),
                        f"{p.get('a', '-')}-{p.get('b', '-')} {_cell(p.get('d_z'))}",
                        _cell(p.get("subjects_needed")),
                    ]
                    + ([it["note"]] if "note" in it else [])
                )
            )
        return "\n".join(lines)
    lines = [
        f"alpha {doc['alpha']:g}, power {doc['power']:g}, {doc['conditions']} conditions, corr {doc['corr']:g}, "
        f"epsilon {doc['epsilon']:g}"
    ]
    a = doc.get("rm_anova")
    if a and "subjects_needed" in a:
        lines.append(f"rm-ANOVA, partial eta^2 {a['eta_squared_partial']:g}: {a['subjects_needed']} subjects")
    elif a:
        lines.append(
            f"rm-ANOVA with {a['subjects']} subjects: smallest partial eta^2 {a['smallest_eta_squared_partial']:.3g}"
        )
    t = doc.get("paired_t")
    if t and "subjects_needed" in t:
        lines.append(f"paired t, d_z {t['d_z']:g}: {t['subjects_needed']} subjects")
    elif t:
        lines.append(f"paired t with {t['subjects']} subjects: smallest d_z {t['smallest_d_z']:.3g}")
    return "\n".join(lines)


__all__ = ["needed", "pd", "pilot_effects", "power_text"]
