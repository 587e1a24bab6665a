"""``exo analyze`` on imperfect input: a trial whose writer died, files that are not trials,
missing paths, the CSV output, and the notebook (DataFrame) API."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from exo_cli import analysis as xa
from exo_cli.analysis.synthetic import SyntheticSpec, write_synthetic_trial
from exo_cli.cli.main import app

runner = CliRunner()
SPEC = SyntheticSpec(cycles=4, seed=5)


@pytest.fixture
def good(tmp_path: Path) -> Path:
    return write_synthetic_trial(tmp_path / "good.h5", SPEC)


def test_running_file_is_analysed_over_complete_cycles_with_a_warning(tmp_path: Path, good: Path) -> None:
    # the writer died 2.5 cycles in: 1 s stand-still, cycles 0 and 1, half of cycle 2
    cut = write_synthetic_trial(tmp_path / "cut.h5", SPEC, status="running", cut_at_s=1 + 8 * 2.5)
    with h5py.File(cut) as f:
        assert f.attrs["status"] == "running"
    res = runner.invoke(app, ["analyze", "--json", str(cut)])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["files"][0]["complete_cycles"] == 2
    assert [c["cycle"] for c in doc["cycles"]] == [0, 1]
    assert "running" in res.stderr and "cut.h5" in res.stderr and res.stderr.count("\n") == 1
    # the two complete cycles give the same numbers as in the complete file
    whole = json.loads(runner.invoke(app, ["analyze", "--json", str(good)]).stdout)
    assert doc["cycles"][1]["tracking"] == whole["cycles"][1]["tracking"]
    assert doc["files"][0]["health"]["incomplete_cycles"] == [2]


def test_bad_files_are_reported_and_the_others_analysed(tmp_path: Path, good: Path) -> None:
    text = tmp_path / "notes.h5"
    text.write_text("not an HDF5 file\n")
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = np.arange(3)
    res = runner.invoke(app, ["analyze", "--json", str(text), str(good), str(other)])
    assert res.exit_code == 1
    doc = json.loads(res.stdout)
    assert [f["path"] for f in doc["files"]] == [str(good)]
    assert [p["path"] for p in doc["problems"]] == [str(text), str(other)]
    assert all(p["reason"].startswith(p["path"]) for p in doc["problems"])
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith("error: ") for line in lines)
    assert "Traceback" not in res.output


def test_table_output_and_missing_path(tmp_path: Path, good: Path) -> None:
    res = runner.invoke(app, ["analyze", str(good)])
    assert res.exit_code == 0
    doc = xa.analyze_files([good])
    assert f"{doc['pooled']['tracking']['rmse_n']:.2f}" in res.stdout
    assert "rmse_pct_peak" in res.stdout and "loop_area_an_mean" in res.stdout
    res = runner.invoke(app, ["analyze", str(tmp_path / "missing.h5")])
    assert res.exit_code == 2
    assert res.stderr.strip() == f"error: {tmp_path / 'missing.h5'}: no such file or folder."


def test_csv_is_written_and_never_overwritten_silently(tmp_path: Path, good: Path) -> None:
    out = tmp_path / "cycles.csv"
    assert runner.invoke(app, ["analyze", str(good), "--csv", str(out)]).exit_code == 0
    with out.open() as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["cycle"]) for r in rows] == [0, 1, 2, 3]
    assert list(rows[0]) == list(xa.CYCLE_COLUMNS)
    doc = xa.analyze_files([good])
    assert float(rows[2]["rmse_n"]) == doc["cycles"][2]["tracking"]["rmse_n"]
    before = out.read_text()
    res = runner.invoke(app, ["analyze", str(good), "--csv", str(out)])
    assert res.exit_code == 1 and "--force" in res.stderr and out.read_text() == before
    assert runner.invoke(app, ["analyze", str(good), "--csv", str(out), "--force"]).exit_code == 0


def test_dataframe_api_agrees_with_analyze(good: Path) -> None:
    df = xa.load_dataframe(good)
    assert df.attrs["complete_cycles"] == [0, 1, 2, 3]
    assert df.attrs["units"]["force"] == "N" and df.attrs["control_mode"] == "closed-loop"
    assert df.attrs["design_stiffness_n"] == 200.0
    doc = xa.analyze_files([good])
    f = doc["files"][0]
    assert xa.rmse_n(df) == pytest.approx(f["tracking"]["rmse_n"], rel=1e-12)
    lin = xa.linearity_metrics(df)
    assert lin["force"]["slope_n"] == pytest.approx(f["linearity"]["force"]["slope_n"], rel=1e-9)
    hy = xa.hysteresis_metrics(df)
    assert hy["loop_area_an_mean"] == pytest.approx(f["hysteresis"]["loop_area_an_mean"], rel=1e-9)
    one = df[df.cycle == 2]
    assert xa.loop_area_an(one) == pytest.approx(doc["cycles"][2]["hysteresis"]["loop_area_an"], rel=1e-9)
    with pytest.raises(ValueError, match="cycles"):
        xa.loop_area_an(df)
    pct, mean, sd = xa.cycle_mean_sd(df, "force")
    assert pct.size == 101 and np.all(sd >= 0) and mean.max() > 150
    table = xa.cycle_table(doc)
    assert list(table.columns) == list(xa.CYCLE_COLUMNS) and len(table) == 4
