"""The statistics agree with closed-form numpy on a small hand-made table: the one-way
repeated-measures ANOVA's F and p (sums of squares: conditions, subjects, error) and the paired
t's t and p (mean difference over its standard error)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from exo_cli.study.stats import outcome_stats

# 5 subjects x 3 conditions (rows: subjects), made up by hand
Y = np.array(
    [
        [30.0, 27.0, 22.0],
        [42.0, 36.0, 35.0],
        [25.0, 24.0, 19.0],
        [38.0, 31.0, 30.0],
        [33.0, 30.0, 24.0],
    ]
)
CONDS = ["off", "half", "full"]


def _long(y: np.ndarray) -> pd.DataFrame:
    return pd.DataFrame(
        [{"subject": f"P{i}", "condition": c, "value": y[i, j]} for i in range(y.shape[0]) for j, c in enumerate(CONDS)]
    )


def _rm_anova(y: np.ndarray) -> tuple[float, float, int, int]:
    n, k = y.shape
    grand = y.mean()
    ss_cond = n * ((y.mean(axis=0) - grand) ** 2).sum()
    ss_subj = k * ((y.mean(axis=1) - grand) ** 2).sum()
    ss_tot = ((y - grand) ** 2).sum()
    ss_err = ss_tot - ss_cond - ss_subj
    df1, df2 = k - 1, (k - 1) * (n - 1)
    f = (ss_cond / df1) / (ss_err / df2)
    return f, float(sps.f.sf(f, df1, df2)), df1, df2


def _paired_t(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    d = a - b
    t = d.mean() / (d.std(ddof=1) / np.sqrt(d.size))
    return float(t), float(2 * sps.t.sf(abs(t), d.size - 1))


def test_rm_anova_matches_closed_form() -> None:
    res = outcome_stats(_long(Y), CONDS)
    assert res["method"].startswith("rm-ANOVA")
    f, p, df1, df2 = _rm_anova(Y)
    a = res["anova"]
    assert a["F"] == pytest.approx(f, rel=1e-9)
    assert a["p_unc"] == pytest.approx(p, rel=1e-9)
    assert (a["df1"], a["df2"]) == (df1, df2)
    # generalised eta squared, one within factor: SS_cond / (SS_cond + SS_subj + SS_err)
    n = Y.shape[0]
    grand = Y.mean()
    ss_cond = n * ((Y.mean(axis=0) - grand) ** 2).sum()
    assert a["ng2"] == pytest.approx(ss_cond / ((Y - grand) ** 2).sum(), rel=1e-9)


def test_paired_t_and_holm_match_closed_form() -> None:
    res = outcome_stats(_long(Y), CONDS)
    got = {(q["a"], q["b"]): q for q in res["pairwise"]}
    col = {c: Y[:, j] for j, c in enumerate(CONDS)}
    ps = {}
    for (a, b), q in got.items():
        t, p = _paired_t(col[a], col[b])
        assert q["t"] == pytest.approx(t, rel=1e-9)
        assert q["p_unc"] == pytest.approx(p, rel=1e-9)
        ps[(a, b)] = p
    # Holm: the i-th smallest of m p values times (m - i), running maximum, capped at 1
    order = sorted(ps, key=ps.get)  # type: ignore[arg-type]
    m, running = len(order), 0.0
    for i, key in enumerate(order):
        running = max(running, min(1.0, (m - i) * ps[key]))
        assert got[key]["p_holm"] == pytest.approx(running, rel=1e-9)


def test_hedges_g_av_and_summary() -> None:
    res = outcome_stats(_long(Y), CONDS)
    q = next(q for q in res["pairwise"] if {q["a"], q["b"]} == {"off", "full"})
    a, b = Y[:, CONDS.index(q["a"])], Y[:, CONDS.index(q["b"])]
    n = a.size
    d = (a.mean() - b.mean()) / np.sqrt((a.var(ddof=1) + b.var(ddof=1)) / 2)
    # pingouin's small-sample correction (Hedges & Olkin): J = 1 - 3 / (4 (2n - 2) - 1)
    g = d * (1 - 3 / (4 * (2 * n - 2) - 1))
    assert q["hedges_g_av"] == pytest.approx(g, rel=1e-6)
    assert q["g_ci95"][0] < g < q["g_ci95"][1]
    s = {x["condition"]: x for x in res["summary"]}
    half = t_ci = Y[:, 1]
    t_ci = sps.t.ppf(0.975, n - 1) * half.std(ddof=1) / np.sqrt(n)
    assert s["half"]["ci95"] == pytest.approx([half.mean() - t_ci, half.mean() + t_ci])


def test_two_conditions_paired_t_only() -> None:
    d = _long(Y)
    d = d[d["condition"] != "half"]
    res = outcome_stats(d, ["off", "full"])
    assert res["method"] == "paired t-test" and "anova" not in res
    t, p = _paired_t(Y[:, 0], Y[:, 2])
    assert abs(res["pairwise"][0]["t"]) == pytest.approx(abs(t))
    assert res["pairwise"][0]["p_unc"] == pytest.approx(p)


def test_missing_condition_uses_mixed_model() -> None:
    d = _long(Y)
    d = d[~((d["subject"] == "P2") & (d["condition"] == "half"))]
    res = outcome_stats(d, CONDS)
    assert res["method"].startswith("mixed model")
    mm = res["mixed_model"]
    assert mm["p"] is not None and mm["p"] < 0.05  # the conditions differ clearly in Y
    assert res["subjects"] == 5  # nobody dropped
