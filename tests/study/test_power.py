"""exo study power: pingouin's power functions, checked against values computed independently
(G*Power 3.1's conventions: the noncentral F with lambda = n m eta^2 / ((1 - eta^2)(1 - rho))
for the repeated-measures ANOVA; the noncentral t with delta = d_z sqrt(n) for the paired t)."""

from __future__ import annotations

import numpy as np
from scipy import stats
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.study.power import needed

runner = CliRunner()


def _power_t(dz: float, n: int, alpha: float = 0.05) -> float:
    df = n - 1
    tc = stats.t.ppf(1 - alpha / 2, df)
    nc = dz * np.sqrt(n)
    return float(stats.nct.sf(tc, df, nc) + stats.nct.cdf(-tc, df, nc))


def _power_rm(eta: float, m: int, n: int, rho: float, alpha: float = 0.05) -> float:
    f2 = eta / (1 - eta)
    lam = f2 * n * m / (1 - rho)
    df1, df2 = m - 1, (n - 1) * (m - 1)
    fc = stats.f.ppf(1 - alpha, df1, df2)
    return float(stats.ncf.sf(fc, df1, df2, lam))


def test_subjects_needed_are_the_smallest_with_power() -> None:
    res = needed(conditions=3, eta_squared=0.1, d=0.8, corr=0.5)
    n = res["rm_anova"]["subjects_needed"]
    assert _power_rm(0.1, 3, n, 0.5) >= 0.8 > _power_rm(0.1, 3, n - 1, 0.5)
    k = res["paired_t"]["subjects_needed"]
    assert _power_t(0.8, k) >= 0.8 > _power_t(0.8, k - 1)


def test_smallest_effect_for_planned_subjects() -> None:
    res = needed(conditions=3, subjects=8)
    dz = res["paired_t"]["smallest_d_z"]
    assert abs(_power_t(dz, 8) - 0.8) < 1e-3
    eta = res["rm_anova"]["smallest_eta_squared_partial"]
    assert abs(_power_rm(eta, 3, 8, 0.5) - 0.8) < 1e-3


def test_cli_and_bad_input() -> None:
    r = runner.invoke(app, ["study", "power", "--eta-squared", "0.1"])
    assert r.exit_code == 0 and "rm-ANOVA, partial eta^2 0.1:" in r.output
    r = runner.invoke(app, ["study", "power", "--eta-squared", "1.5"])
    assert r.exit_code == 2 and r.output.strip() == "error: --eta-squared must lie between 0 and 1."
    r = runner.invoke(app, ["study", "power"])
    assert r.exit_code == 2 and "give an effect" in r.output
