"""Repeated-measures statistics of one outcome (design/study.md "Analysis"), with pingouin and
statsmodels; nothing here is computed by hand but the arrangement of their results.

- Three or more conditions, every subject in every condition: one-way repeated-measures ANOVA
  (``pingouin.rm_anova``, ``correction=True``): F, the uncorrected p and the Greenhouse-Geisser
  corrected p, Mauchly's test (``pingouin.sphericity``); the corrected p is the one used when
  Mauchly's test rejects sphericity at 0.05 (Greenhouse & Geisser 1959; Mauchly 1940); effect
  size generalised eta squared (``ng2``; Olejnik & Algina 2003; Bakeman 2005).
- Then paired t-tests between every pair (``pingouin.pairwise_tests``, Holm 1979 correction) and
  Hedges' g_av (Lakens 2013: the mean difference over the average SD, bias-corrected) from
  ``pingouin.compute_effsize(paired=True, eftype="hedges")`` with its 95 % CI from
  ``pingouin.compute_esci(paired=True)``. pingouin's paired d divides by sqrt((SD1^2 + SD2^2)/2)
  (the root mean square of the SDs), Lakens' d_av by (SD1 + SD2)/2: the same when the SDs are
  equal, and pingouin's slightly smaller otherwise; its CI uses the normal-theory SE
  sqrt(1/n + d^2/(2n)) with a t quantile on n - 1 df.
- Two conditions: the paired t-test alone.
- A subject missing a condition: a linear mixed model (``statsmodels`` ``mixedlm``, condition
  fixed, subject random intercept, REML), its Wald test of the condition terms, instead of
  dropping the subject; the result says which was used.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import pandas as pd

ALPHA = 0.05


def require_study_extra(what: str) -> None:
    """One sentence, not a traceback, when the statistics libraries are missing."""
    import importlib.util

    missing = [m for m in ("pingouin", "statsmodels", "pyarrow") if importlib.util.find_spec(m) is None]
    if missing:
        from exo_cli.errors import ExoError

        raise ExoError(f"{what} needs {', '.join(missing)}: pip install 'exo-cli[study]'.", exit_code=2)


def _f(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def group_summary(means: pd.DataFrame, conditions: list[str]) -> list[dict[str, Any]]:
    """Per condition: n, mean, SD and the 95 % CI of the mean (Student t, n - 1 df) over the
    per-subject means."""
    from scipy import stats

    out = []
    for c in conditions:
        x = means.loc[means["condition"] == c, "value"].to_numpy(dtype=float)
        n = int(x.size)
        mean = float(x.mean()) if n else float("nan")
        sd = float(x.std(ddof=1)) if n > 1 else float("nan")
        lo, hi = stats.t.interval(0.95, n - 1, loc=mean, scale=sd / math.sqrt(n)) if n > 1 and sd > 0 else (mean, mean)
        out.append({"condition": c, "n": n, "mean": _f(mean), "sd": _f(sd), "ci95": [_f(lo), _f(hi)]})
    return out


def subject_means(rows: pd.DataFrame) -> pd.DataFrame:
    """The per-subject mean per condition (over cycles, repetitions, channels and phases)."""
    return rows.groupby(["subject", "condition"], as_index=False)["value"].mean()


def _pairs(means: pd.DataFrame, conditions: list[str]) -> list[dict[str, Any]]:
    import pingouin as pg

    wide = means.pivot(index="subject", columns="condition", values="value").dropna()
    if wide.shape[0] < 2:
        return []  # a paired test needs two subjects with every condition
    data = means[means["subject"].isin(wide.index)].copy()
    # the study's order of conditions (pingouin keeps a categorical's order in its pairs)
    data["condition"] = pd.Categorical(data["condition"], categories=conditions, ordered=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tab = pg.pairwise_tests(
            data=data,
            dv="value",
            within="condition",
            subject="subject",
            padjust="holm",
            effsize="hedges",
        )
    out = []
    for _, r in tab.iterrows():
        a, b = str(r["A"]), str(r["B"])
        x, y = wide[a].to_numpy(dtype=float), wide[b].to_numpy(dtype=float)
        g = float(pg.compute_effsize(x, y, paired=True, eftype="hedges"))
        ci = pg.compute_esci(stat=g, nx=len(x), ny=len(y), paired=True, eftype="cohen", confidence=0.95)
        out.append(
            {
                "a": a,
                "b": b,
                "n": len(x),
                "mean_diff": _f(np.mean(x - y)),
                "t": _f(r.get("T")),
                "df": _f(r.get("dof")),
                "p_unc": _f(r.get("p_unc")),
                "p_holm": _f(r.get("p_corr", r.get("p_unc"))),
                "hedges_g_av": _f(g),
                "g_ci95": [_f(ci[0]), _f(ci[1])],
            }
        )
    return out


def _anova(means: pd.DataFrame) -> dict[str, Any]:
    import pingouin as pg

    n_subjects = int(means["subject"].nunique())
    kw: dict[str, Any] = {"data": means, "dv": "value", "within": "condition", "subject": "subject"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            aov = pg.rm_anova(**kw, correction=True, detailed=False)
            sph = pg.sphericity(**kw)
            w, p_mauchly = _f(sph.W), _f(sph.pval)
        except (ZeroDivisionError, np.linalg.LinAlgError, ValueError):
            # pingouin computes Mauchly's test inside rm_anova; a degenerate table (e.g. a
            # condition without variance) stops both: the ANOVA is reported as not possible
            return {
                "test": "one-way repeated-measures ANOVA (pingouin.rm_anova)",
                "p": None,
                "note": f"not computable on this table ({n_subjects} subjects)",
            }
    r = aov.iloc[0]
    p_unc = _f(r["p_unc"])
    p_gg = _f(r.get("p_GG_corr"))
    rejected = p_mauchly is not None and p_mauchly < ALPHA
    out = {
        "test": "one-way repeated-measures ANOVA (pingouin.rm_anova)",
        "F": _f(r["F"]),
        "df1": _f(r["ddof1"]),
        "df2": _f(r["ddof2"]),
        "p_unc": p_unc,
        "p_gg": p_gg,
        "epsilon_gg": _f(r.get("eps")),
        "mauchly_w": w,
        "mauchly_p": p_mauchly,
        "sphericity_rejected": bool(rejected),
        "p": p_gg if rejected and p_gg is not None else p_unc,
        "p_used": "Greenhouse-Geisser" if rejected else "uncorrected",
        "ng2": _f(r.get("ng2")),
    }
    if p_mauchly is None:
        out["note"] = f"Mauchly's test is not possible with {n_subjects} subjects: uncorrected p only"
    return out


def _mixed(means: pd.DataFrame, conditions: list[str]) -> dict[str, Any]:
    import statsmodels.formula.api as smf

    data = means.copy()
    data["condition"] = pd.Categorical(data["condition"], categories=conditions)
    test = "linear mixed model (statsmodels mixedlm: condition fixed, subject random intercept, REML)"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            model = smf.mixedlm("value ~ C(condition)", data, groups=data["subject"])
            res = model.fit(reml=True)
            wald = res.wald_test_terms(scalar=True)
            table = wald.table if hasattr(wald, "table") else wald.summary_frame()
            row = table.loc["C(condition)"]
        except (np.linalg.LinAlgError, ValueError, KeyError, ZeroDivisionError):
            # too few subjects seen in more than one condition (a singular Hessian): not fitted
            n = int(data["subject"].nunique())
            return {
                "test": test,
                "wald_chi2": None,
                "df": None,
                "p": None,
                "coefficients": {},
                "reference": conditions[0],
                "note": f"not computable on this table ({n} subjects, {len(data)} subject means)",
            }
    coefs = {str(k): {"estimate": _f(v), "p": _f(res.pvalues[k])} for k, v in res.fe_params.items() if k != "Intercept"}
    return {
        "test": test,
        "wald_chi2": _f(row["statistic"]),
        "df": _f(row["df_constraint"]) if "df_constraint" in row else None,
        "p": _f(row["pvalue"]),
        "coefficients": coefs,
        "reference": conditions[0],
    }


def outcome_stats(means: pd.DataFrame, conditions: list[str]) -> dict[str, Any]:
    """Everything design/study.md asks for one outcome, from its per-subject means."""
    present = [c for c in conditions if c in set(means["condition"])]
    wide = means.pivot(index="subject", columns="condition", values="value")
    missing = bool(wide.reindex(columns=present).isna().to_numpy().any())
    out: dict[str, Any] = {
        "conditions": present,
        "subjects": int(wide.shape[0]),
        "summary": group_summary(means, present),
    }
    if len(present) < 2 or wide.shape[0] < 2:
        out["method"] = "none: fewer than two conditions or subjects"
        return out
    if missing:
        out["method"] = "mixed model (a subject misses a condition)"
        out["mixed_model"] = _mixed(means, present)
        out["pairwise"] = _pairs(means, present)  # on the subjects with both conditions of each pair
        return out
    if len(present) >= 3 and wide.shape[0] >= 3:
        out["method"] = "rm-ANOVA + paired t (Holm)"
        out["anova"] = _anova(means)
    elif len(present) >= 3:
        out["method"] = "paired t (Holm) only: the rm-ANOVA and Mauchly's test need at least 3 subjects"
    else:
        out["method"] = "paired t-test"
    out["pairwise"] = _pairs(means, present)
    return out


def agreement(pred: pd.DataFrame) -> dict[str, Any]:
    """Model beside measurement (design/emg.md): columns subject, condition, predicted,
    measured (reductions in %). Repeated-measures correlation (``pingouin.rm_corr``; Bakdash &
    Marusich 2017) and Bland-Altman bias and 95 % limits of agreement (Bland & Altman 1986:
    mean difference +- 1.96 SD of the differences, measured - predicted, over all pairs)."""
    import pingouin as pg

    d = pred.dropna()
    out: dict[str, Any] = {"pairs": int(len(d))}
    if len(d) >= 2:
        diff = (d["measured"] - d["predicted"]).to_numpy(dtype=float)
        bias, sd = float(diff.mean()), float(diff.std(ddof=1))
        out["bland_altman"] = {"bias": _f(bias), "sd": _f(sd), "loa": [_f(bias - 1.96 * sd), _f(bias + 1.96 * sd)]}
    per = d.groupby("subject").size()
    if len(per) >= 3 and (per >= 2).all():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rc = pg.rm_corr(data=d, x="predicted", y="measured", subject="subject")
        r = rc.iloc[0]
        out["rm_corr"] = {"r": _f(r["r"]), "df": _f(r["dof"]), "p": _f(r["pval"]), "ci95": [_f(v) for v in r["CI95"]]}
    else:
        out["rm_corr"] = None
        out["rm_corr_note"] = "needs at least 3 subjects with 2 or more assisted conditions each"
    return out
