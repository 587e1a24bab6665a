"""A CSV logged at a jittery 1 kHz (time stamps +-0.2 ms) imports, is resampled onto a uniform
grid, and analyses within 1 % of the uniform original (issue 16)."""

from __future__ import annotations

import math
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
from typer.testing import CliRunner

from exo_cli.analysis import analyze_files
from exo_cli.cli.main import app

#: the metrics compared relatively (1 %); intercepts and biases are near 0 N, so they are
#: compared against 1 % of the peak reference force instead
RELATIVE = {
    "tracking": ("rmse_n", "mae_n", "max_abs_error_n", "peak_ref_n", "rmse_pct_peak"),
    "hysteresis": ("loop_area_an_mean", "loop_area_an_sd", "max_branch_gap_a", "branch_ratio"),
    "linearity.force": ("slope_n", "r2"),
    "linearity.force_ref": ("slope_n", "r2"),
    "linearity": ("slope_ratio",),
}
ABSOLUTE = {"tracking": ("bias_n",), "linearity.force": ("intercept_n",), "linearity.force_ref": ("intercept_n",)}


def _get(doc: dict[str, object], section: str, key: str) -> float:
    node: object = doc
    for part in section.split("."):
        node = node[part]  # type: ignore[index]
    return float(node[key])  # type: ignore[index]


def test_jittery_csv_analyses_like_the_uniform_original(sim_trial: Path, tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["export", str(sim_trial), "-f", "csv", "--out", str(tmp_path / "csv"), "--with-map"])
    assert res.exit_code == 0, res.output
    src = tmp_path / "csv" / "signals.csv"
    lines = src.read_text().splitlines(keepends=True)
    frame = pd.read_csv(src, skiprows=[1])
    rng = np.random.default_rng(16)
    t = frame["time"].to_numpy()
    jitter = rng.uniform(-0.2e-3, 0.2e-3, t.size)
    jitter[0] = 0.0
    frame["time"] = t + jitter  # the same samples, stamped by a clock that jitters +-0.2 ms
    jittery = tmp_path / "jittery.csv"
    with jittery.open("w") as fh:
        fh.writelines(lines[:2])
        frame.to_csv(fh, header=False, index=False)
    out = tmp_path / "jittery.h5"
    res = CliRunner().invoke(
        app, ["import", str(jittery), "--map", str(tmp_path / "csv" / "import_map.toml"), "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    assert "resampled" in res.output
    with h5py.File(out, "r") as f:
        assert bool(f.attrs["import_resampled"])
        assert "resampled from" in f.attrs["import_time_base"]
        time = f["signals/time"][()]
    np.testing.assert_allclose(np.diff(time), 1e-3, rtol=1e-9)  # uniform now

    a = analyze_files([sim_trial])["pooled"]
    b = analyze_files([out])["pooled"]
    assert a["cycles"] == b["cycles"] == 3
    worst = 0.0
    for section, keys in RELATIVE.items():
        for key in keys:
            va, vb = _get(a, section, key), _get(b, section, key)
            rel = abs(vb - va) / abs(va)
            worst = max(worst, rel)
            assert rel < 0.01, (section, key, va, vb)
    scale = _get(a, "tracking", "peak_ref_n")
    for section, keys in ABSOLUTE.items():
        for key in keys:
            assert math.isclose(_get(a, section, key), _get(b, section, key), abs_tol=0.01 * scale), (section, key)
    assert worst > 0.0  # resampling did change something: the comparison is not of a file with itself
