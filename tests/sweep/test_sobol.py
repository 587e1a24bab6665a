"""Sobol' sensitivity through exo sweep and exo analyze --sensitivity: the Ishigami function's known
indices (an analytic model in place of the simulated trial), and a small study of the plant."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent

pytest.importorskip("pyarrow")
pytest.importorskip("SALib")

ISHIGAMI = """
name = "ishigami"
protocol = "{protocol}"
subjects = ["S1"]
model = "ishigami_model:evaluate"
metrics = ["ishigami"]
batch_size = 5000

[sampling]
method = "sobol"
samples = {samples}
seed = 3

[[parameters]]
name = "x1"
distribution = "uniform"
low = -3.141592653589793
high = 3.141592653589793

[[parameters]]
name = "x2"
distribution = "uniform"
low = -3.141592653589793
high = 3.141592653589793

[[parameters]]
name = "x3"
distribution = "uniform"
low = -3.141592653589793
high = 3.141592653589793
"""


def _run(args: list[str]) -> str:
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    return res.output


def test_ishigami_indices_through_sweep_and_analyze(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(HERE))
    from ishigami_model import exact_indices

    spec = tmp_path / "ishigami.toml"
    spec.write_text(ISHIGAMI.format(protocol=ROOT / "protocols" / "stoop-8s.toml", samples=1024))
    table = tmp_path / "ishigami.parquet"
    _run(["sweep", str(spec), "--out", str(table), "--workers", "1"])
    doc = json.loads(_run(["analyze", str(table), "--sensitivity", "--json"]))
    assert doc["schema"] == "exo-sensitivity/1" and doc["points"] == 1024 * 5
    # the bootstrap is seeded: the same table gives the same CIs
    assert json.loads(_run(["analyze", str(table), "--sensitivity", "--json"])) == doc
    rows = {r["parameter"]: r for r in doc["outcomes"]["ishigami"]["indices"]}
    exact = exact_indices()
    for name, (s1, st) in exact.items():
        r = rows[name]
        # the estimate within 0.05 of the closed form, and the closed form within its 95 % CI
        # widened by the estimator's bias at this N (about 0.02)
        assert abs(r["S1"] - s1) < 0.05 and abs(r["ST"] - st) < 0.05, (name, r, (s1, st))
        assert r["S1_low"] - 0.02 <= s1 <= r["S1_high"] + 0.02, (name, r)
        assert r["ST_low"] - 0.02 <= st <= r["ST_high"] + 0.02, (name, r)
        assert r["S1_high"] - r["S1_low"] < 0.2
    # sorted by total index: x1, x2, x3
    assert [r["parameter"] for r in doc["outcomes"]["ishigami"]["indices"]] == ["x1", "x2", "x3"]
    text = _run(["analyze", str(table), "--sensitivity"])
    assert "S1 (first order)" in text and "x3" in text
    out = tmp_path / "figs"
    _run(["plot-figures", str(table), "--only", "sweep_sobol", "-o", str(out), "--format", "png"])
    assert (out / "sweep_sobol.png").stat().st_size > 10_000


def test_sensitivity_refuses_a_sweep_that_is_not_sobol(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(HERE))
    spec = tmp_path / "lhs.toml"
    spec.write_text(
        ISHIGAMI.format(protocol=ROOT / "protocols" / "stoop-8s.toml", samples=20).replace('"sobol"', '"random"')
    )
    table = tmp_path / "lhs.parquet"
    _run(["sweep", str(spec), "--out", str(table), "--workers", "1"])
    res = CliRunner().invoke(app, ["analyze", str(table), "--sensitivity"])
    assert res.exit_code != 0 and "not a Sobol' sweep" in res.output and "Traceback" not in res.output


def test_sobol_with_a_grid_is_refused(tmp_path: Path) -> None:
    spec = tmp_path / "bad.toml"
    spec.write_text(
        f'protocol = "{ROOT / "protocols" / "stoop-8s.toml"}"\n[sampling]\nmethod = "sobol"\nsamples = 8\n'
        '[[parameters]]\npath = "plant.cable.mu"\nvalues = [0.1, 0.2]\n'
        '[[parameters]]\npath = "plant.imu.latency_s"\n[[parameters]]\npath = "plant.cable.slip_distance_m"\n'
    )
    res = CliRunner().invoke(app, ["sweep", str(spec), "--out", str(tmp_path / "x.parquet")])
    assert res.exit_code == 2 and "plant.cable.mu is a grid" in res.output, res.output


def test_plant_parameters_default_to_plant_md_ranges(tmp_path: Path) -> None:
    """A parameter given by path alone is drawn over design/plant.md's range (params.plant_spread),
    and a small Sobol' study of the simulated plant runs end to end (1 cycle, 2 base samples)."""
    from exo_cli.plant_params import plant_spread
    from exo_cli.sweep.plan import load_plan

    spec = tmp_path / "plant.toml"
    spec.write_text(
        f'protocol = "{ROOT / "protocols" / "stoop-8s.toml"}"\ncycles = 1\nsubjects = ["S1"]\n'
        '[sampling]\nmethod = "sobol"\nsamples = 2\nseed = 1\n'
        '[[parameters]]\npath = "plant.imu.latency_s"\n[[parameters]]\npath = "plant.cable.slip_distance_m"\n'
    )
    plan = load_plan(spec)
    lo, hi = plant_spread("imu.latency_s")
    values = [pt.values["plant.imu.latency_s"] for pt in plan.points]
    assert len(plan.points) == 2 * 4 and min(values) >= lo and max(values) <= hi
    table = tmp_path / "plant.parquet"
    _run(["sweep", str(spec), "--out", str(table), "--workers", "1"])
    doc = json.loads(_run(["analyze", str(table), "--sensitivity", "--json"]))
    assert set(doc["outcomes"]) >= {"tracking.rmse_n", "hysteresis.loop_area_an_mean"}
    assert {r["parameter"] for r in doc["outcomes"]["tracking.rmse_n"]["indices"]} == set(doc["parameters"])
