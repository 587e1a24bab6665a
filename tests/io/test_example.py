"""The shipped example (data/daq_example.csv + data/daq_example_map.toml) imports, converts its
units as the map says, is resampled, and analyses and plots (issue 16)."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.io.mapping import load_map

ROOT = Path(__file__).resolve().parents[2]
CSV = ROOT / "data" / "daq_example.csv"
MAP = ROOT / "data" / "daq_example_map.toml"


@pytest.fixture(scope="module")
def imported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("example") / "P02.h5"
    res = CliRunner().invoke(app, ["import", str(CSV), "--map", str(MAP), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "3 cycles" in res.output and "resampled" in res.output
    return out


def test_example_is_small() -> None:
    assert CSV.stat().st_size < 1_000_000


def test_example_map_parses() -> None:
    m = load_map(MAP)
    assert m.signals["force"].unit == "V" and m.signals["force"].gain == 100.0
    assert m.cycles is not None and m.time.unit == "ms"


def test_units_are_converted(imported: Path) -> None:
    raw = pd.read_csv(CSV, comment="#")
    t_src = (raw["t_ms"].to_numpy() - raw["t_ms"].iloc[0]) / 1e3
    with h5py.File(imported, "r") as f:
        sig = {k: f["signals"][k][()] for k in f["signals"]}
        precision = {k: float(f["signals"][k].attrs.get("precision", 0.0)) for k in f["signals"]}
        assert f["signals/force"].attrs["source_column"] == "loadcell_V"
        assert f["signals/trunk_acceleration"].attrs["estimated"].startswith("d2(trunk_angle)")
        assert f.attrs["subject"] == "P02" and f.attrs["rate_hz"] == 250.0
        assert f.attrs["imported_from"] == "daq_example.csv"
    np.testing.assert_allclose(np.diff(sig["time"]), 1 / 250.0, rtol=1e-9)
    # the trial's samples are the source's, converted, at the uniform grid's times
    force = np.interp(sig["time"], t_src, 100.0 * (raw["loadcell_V"].to_numpy() - 0.012))
    # stored rounded to each channel's precision (trial-format.md "Storage"): at most half of it off
    np.testing.assert_allclose(sig["force"], force, atol=0.5 * precision["force"] + 1e-12)
    angle = np.interp(sig["time"], t_src, np.radians(raw["imu_pitch_deg"].to_numpy()))
    np.testing.assert_allclose(sig["trunk_angle"], angle, atol=0.5 * precision["trunk_angle"] + 1e-12)
    current = np.interp(sig["time"], t_src, raw["motor_I_mA"].to_numpy() / 1e3)
    np.testing.assert_allclose(sig["motor_current"], current, atol=0.5 * precision["motor_current"] + 1e-12)
    assert np.all(np.isnan(sig["velocity_ref"]))  # not in the log
    assert set(np.unique(sig["cycle"])) == {-1, 0, 1, 2}


def test_example_analyses_and_plots(imported: Path, tmp_path: Path) -> None:
    import json

    res = CliRunner().invoke(app, ["analyze", "--json", str(imported)])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["pooled"]["cycles"] == 3
    assert 150.0 < doc["pooled"]["linearity"]["force"]["slope_n"] < 250.0  # about the 200 N of eq. (14)
    res = CliRunner().invoke(
        app, ["plot-figures", str(imported), "--out", str(tmp_path), "--only", "fig12,fig13", "--format", "png"]
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "fig12.png").stat().st_size > 0 and (tmp_path / "fig13.png").stat().st_size > 0


def test_force_overwrites_only_when_asked(imported: Path) -> None:
    before = imported.read_bytes()
    res = CliRunner().invoke(app, ["import", str(CSV), "--map", str(MAP), "--out", str(imported)])
    assert res.exit_code == 1 and imported.read_bytes() == before
    res = CliRunner().invoke(app, ["import", str(CSV), "--map", str(MAP), "--out", str(imported), "--force", "-q"])
    assert res.exit_code == 0 and res.output == ""
