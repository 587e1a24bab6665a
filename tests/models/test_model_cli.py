"""``exo model`` commands through typer's CliRunner, and the reproduce report's model results."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.models.report import PAPER_VALUES_PATH, model_results, paper_values
from exo_cli.trial.schema import ROOT_ATTRS, SIGNALS
from exo_cli.trial.writer import write_trial_file

runner = CliRunner()


def run(*args: str) -> tuple[int, str]:
    res = runner.invoke(app, ["model", *args])
    return res.exit_code, res.output


def run_json(*args: str) -> dict:
    code, out = run(*args, "--json")
    assert code == 0, out
    doc = json.loads(out)
    assert doc["schema"] == "exo-model/1"
    return doc


def synthetic_trial(path: Path, n_cycles: int = 3, gain: float = 200.0) -> Path:
    """A small complete trial: raised-cosine stoops to 100 deg, force = gain sin(theta)."""
    rate, period = 100.0, 8.0
    t = np.arange(0.0, 2.0 + n_cycles * period, 1 / rate)
    tc = t - 1.0
    cyc = np.where((tc >= 0) & (tc < n_cycles * period), np.floor(tc / period), -1).astype(np.int32)
    ph = np.mod(tc, period) / period
    theta = np.where(cyc >= 0, np.radians(100.0) * 0.5 * (1 - np.cos(2 * np.pi * ph)), 0.0)
    sig = {c.name: np.zeros(t.size, dtype=c.dtype) for c in SIGNALS}
    sig.update(
        time=t,
        trunk_angle=theta,
        force_ref=gain * np.sin(theta),
        force=gain * np.sin(theta),
        cycle=cyc,
        phase=np.where(cyc >= 0, (ph >= 0.5).astype(np.int8), -1).astype(np.int8),
    )
    attrs = {
        "software_version": "test",
        "created_utc": "2024-01-01T00:00:00Z",
        "plant": "sim",
        "subject": "S1",
        "load_kg": 10.0,
        "control_mode": "closed-loop",
        "rate_hz": rate,
        "protocol_toml": "",
        "config_json": "{}",
        "seed": 1,
    }
    assert set(attrs) == set(ROOT_ATTRS) - {"schema", "status", "abort_reason"}
    return write_trial_file(path, attrs, sig)


def test_rom_table_and_json() -> None:
    code, out = run("rom")
    assert code == 0 and "20.00 deg" in out and "yes" in out and "NO" not in out
    doc = run_json("rom", "-n", "3")
    rows = {r["motion"]: r for r in doc["rows"]}
    assert not rows["flexion"]["ok"] and rows["flexion"]["min_discs"] == 4
    assert doc["beta_rad"] == pytest.approx(math.radians(20.0), abs=2e-4)
    assert run_json("rom", "--beta", "30")["beta_rad"] == pytest.approx(math.radians(30))


def test_steer_json_has_the_golden_chord_value() -> None:
    doc = run_json("steer")
    rows = {round(math.degrees(r["bending_rad"])): r for r in doc["rows"]}
    assert 100 * rows[100]["chord_m"] == pytest.approx(5.23, abs=0.005)
    assert 100 * rows[70]["chord_m"] == pytest.approx(3.66, abs=0.005)
    assert rows[70]["calibrated_m"] == pytest.approx(0.0262) and rows[70]["paper_m"] == 0.0262
    code, out = run("steer")
    assert code == 0 and "5.23" in out and "2.62" in out


def test_forces_odd_and_even() -> None:
    even = run_json("forces", "-n", "20")
    odd = run_json("forces", "-n", "19", "--cable-force", "100")
    assert even["parity"] == "even" and even["rows"][-1]["moment_nm"] > 0
    assert odd["parity"] == "odd" and odd["rows"][-1]["moment_nm"] == 0
    assert odd["rows"][0]["backbone_n"] == pytest.approx(200.0)  # 100 x 30/15
    assert "even-moment" in even["flags"] and "fig3-caption" in odd["flags"]
    code, out = run("forces")
    assert code == 0 and "[bending-ignored]" in out  # markup escaped, flag shown


def test_spine_prescribed() -> None:
    doc = run_json("spine")
    red = doc["reductions"]
    assert red["compression"]["peak_without_n"] == pytest.approx(3429, abs=1)
    assert red["shear"]["peak_with_n"] == pytest.approx(339, abs=1)
    assert doc["clipped_samples"] > 0
    lighter = run_json("spine", "--mass", "60", "--height", "1.6")
    assert lighter["reductions"]["compression"]["peak_without_n"] < 3429
    code, out = run("spine")
    assert code == 0 and "peak-to-peak" in out and "same instant" in out and "clipped" in out


def test_spine_trial(tmp_path: Path) -> None:
    path = synthetic_trial(tmp_path / "t.h5")
    doc = run_json("spine", "--trial", str(path))
    assert doc["mode"] == "trial" and len(doc["cycles"]) == 3
    assert doc["transmission"]["exo_force_per_tension"] == 1.0
    assert (
        doc["parameters"][[p["name"] for p in doc["parameters"]].index("load_mass_kg")]["value"] == 10.0
    )  # the trial's load_kg
    c = doc["cycles"][0]
    assert c["peak_tension_n"] == pytest.approx(200.0, abs=0.5)
    assert c["peak_exo_moment_nm"] == pytest.approx(70.0, abs=0.5)
    p2p = c["reductions"]["compression"]["peak_to_peak_pct"]
    lever = run_json("spine", "--trial", str(path), "--transmission", "cable-lever")
    assert lever["cycles"][0]["reductions"]["compression"]["peak_to_peak_pct"] < 0.15 * p2p
    half = run_json("spine", "--trial", str(path), "--transmission", "0.5")
    assert half["cycles"][0]["peak_f_exo_n"] == pytest.approx(100.0, abs=0.5)
    code, out = run("spine", "--trial", str(path))
    assert code == 0 and "cable tension" in out and "all" in out


def test_user_errors_are_one_line(tmp_path: Path) -> None:
    code, out = run("rom", "--radius", "-1")
    assert code == 2 and "error:" in out and "Traceback" not in out
    code, out = run("spine", "--trial", str(tmp_path / "missing.h5"))
    assert code != 0 and "no such file" in out and "Traceback" not in out
    path = synthetic_trial(tmp_path / "t.h5", n_cycles=1)
    code, out = run("spine", "--trial", str(path), "--transmission", "lots")
    assert code == 2 and "--transmission" in out


def test_help_says_degrees() -> None:
    res = runner.invoke(app, ["model", "rom", "--help"])
    assert res.exit_code == 0 and "[deg]" in res.output


def test_model_results_for_the_report() -> None:
    rows = model_results()
    keys = {"name", "computed", "unit", "paper", "paper_source", "note"}
    assert all(keys <= set(r) and r["note"] and r["paper_source"] for r in rows)
    beta = next(r for r in rows if r["name"].startswith("range of motion per joint"))
    assert beta["computed"] == pytest.approx(20.0, abs=0.01) and beta["paper"] == 20.0
    cable = next(r for r in rows if "100 deg" in r["name"])
    assert cable["computed"] == pytest.approx(5.23, abs=0.005) and cable["paper"] == 5.23
    comp = [r for r in rows if r["name"].startswith("peak L5/S1 compression")]
    assert [r["paper"] for r in comp] == [3751.0, 2362.0]
    assert comp[0]["computed"] == pytest.approx(3429, abs=1)
    shear = [r for r in rows if r["name"].startswith("peak L5/S1 shear")]
    assert [r["paper"] for r in shear] == [561.0, 336.0]
    fe = next(r for r in rows if "erector" in r["name"])
    assert fe["paper"] is None and "fascicle" in fe["note"]
    assert len({r["name"] for r in rows}) == len(rows)


def test_paper_values_file_names_its_sources() -> None:
    with PAPER_VALUES_PATH.open("rb") as fh:
        data = tomllib.load(fh)
    for entry in data.values():
        assert entry["source"] and "value" in entry and entry["unit"]
    assert paper_values()["compression_without"]["value"] == 3751.0
