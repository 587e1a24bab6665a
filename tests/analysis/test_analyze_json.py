"""``exo analyze --json`` against an independent computation from the raw HDF5 datasets, written
straight from design/metrics.md with h5py, numpy and scipy (none of exo_cli's analysis code), to
1e-9 relative. On synthetic trials and on the simulator's trials."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from scipy.signal import savgol_filter
from typer.testing import CliRunner

from exo_cli.analysis.synthetic import SyntheticSpec, write_synthetic_trial
from exo_cli.cli.main import app

RTOL = 1e-9
runner = CliRunner()


@pytest.fixture(scope="module")
def synthetic_files(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    out = tmp_path_factory.mktemp("synthetic")
    return [
        write_synthetic_trial(out / "a.h5", SyntheticSpec(cycles=3, seed=1, subject="S1")),
        write_synthetic_trial(out / "b.h5", SyntheticSpec(cycles=4, seed=2, subject="S2", peak_angle_rad=1.7)),
        write_synthetic_trial(
            out / "c.h5",
            SyntheticSpec(cycles=3, seed=3, subject="S3", control_mode="open-loop", lag_s=0.12, friction_mu=0.3),
        ),
    ]


# --- the independent computation ----------------------------------------------------------------


def raw(path: Path) -> dict[str, Any]:
    with h5py.File(path, "r") as f:
        s = f["signals"]
        d = {k: s[k][()] for k in ("time", "trunk_angle", "force", "force_ref", "motor_current", "cycle")}
        law = s["force_ref_law"][()] if "force_ref_law" in s else None
        # written as NaN when the writer did not know it: "unknown", as if absent (trial-format.md)
        d["force_ref_law"] = None if law is None or np.isnan(law).all() else law
        d["status"] = f.attrs["status"]
        d["rate"] = float(f.attrs["rate_hz"])
    return d


def tracking(force: np.ndarray, ref: np.ndarray, law: np.ndarray | None = None) -> dict[str, float | None]:
    e = force - ref
    rmse = float(np.sqrt(np.mean(e**2)))
    return {
        "rmse_law_n": None if law is None else float(np.sqrt(np.mean((force - law) ** 2))),
        "rmse_n": rmse,
        "mae_n": float(np.mean(np.abs(e))),
        "max_abs_error_n": float(np.max(np.abs(e))),
        "bias_n": float(np.mean(e)),
        "peak_ref_n": float(np.max(ref)),
        "rmse_pct_peak": 100 * rmse / float(np.max(ref)),
    }


def fit(x: np.ndarray, y: np.ndarray) -> dict[str, float]:
    slope, intercept = np.polyfit(x, y, 1)
    r2 = 1 - np.sum((y - (slope * x + intercept)) ** 2) / np.sum((y - np.mean(y)) ** 2)
    return {"slope_n": float(slope), "intercept_n": float(intercept), "r2": float(r2)}


def hysteresis_of_cycle(f: np.ndarray, i: np.ndarray, rate: float) -> dict[str, Any]:
    xs, ys = np.append(f, f[0]), np.append(i, i[0])  # closed: last sample back to the first
    area = abs(np.sum(0.5 * (ys[1:] + ys[:-1]) * np.diff(xs)))
    window = 2 * round(0.05 * rate) + 1  # 0.1 s
    slope = savgol_filter(f, window, 2, deriv=1, mode="interp")
    lo, hi = f.min() + 0.1 * (f.max() - f.min()), f.min() + 0.9 * (f.max() - f.min())
    edges = np.linspace(lo, hi, 21)
    load, unload = [], []
    for k in range(20):
        inside = (f >= edges[k]) & ((f < edges[k + 1]) if k < 19 else (f <= edges[k + 1]))
        a, b = inside & (slope > 0), inside & (slope < 0)
        if a.any() and b.any():
            load.append(i[a].mean())
            unload.append(i[b].mean())
    load_a, unload_a = np.array(load), np.array(unload)
    loading_higher = load_a.mean() >= unload_a.mean()
    high, low = (load_a, unload_a) if loading_higher else (unload_a, load_a)
    return {
        "loop_area_an": area,
        "max_branch_gap_a": float(np.max(np.abs(load_a - unload_a))),
        "branch_ratio": float(high.mean() / low.mean()),  # metrics.md: a ratio of means
        "higher_branch": "loading" if loading_higher else "unloading",
        "load": load_a,
        "unload": unload_a,
    }


def pooled_ratio(hyst: list[dict[str, Any]]) -> float:
    """The ratio of the branch means over all cycles' bins (metrics.md, "Output")."""
    load = np.concatenate([h["load"] for h in hyst]).mean()
    unload = np.concatenate([h["unload"] for h in hyst]).mean()
    return float(max(load, unload) / min(load, unload))


def independent(paths: list[Path]) -> dict[str, Any]:
    files: list[dict[str, Any]] = []
    cycles: list[dict[str, Any]] = []
    pooled: dict[str, list[Any]] = {k: [] for k in ("force", "force_ref", "x", "hyst", "law")}
    for path in paths:
        d = raw(path)
        c = d["cycle"]
        keep = c >= 0
        ids = np.unique(c[keep])
        if d["status"] != "complete":  # complete cycles: the trial moved past them
            ids = np.array([k for k in ids if np.flatnonzero(c == k)[-1] < c.size - 1])
            keep = np.isin(c, ids)
        f, r, x = d["force"][keep], d["force_ref"][keep], np.sin(d["trunk_angle"][keep])
        law = d["force_ref_law"]
        pooled["law"].append(None if law is None else law[keep])
        per_cycle = []
        for k in ids:
            m = c == k
            h = hysteresis_of_cycle(d["force"][m], d["motor_current"][m], d["rate"])
            per_cycle.append(h)
            cycles.append(
                {
                    "path": str(path),
                    "cycle": int(k),
                    "tracking": tracking(d["force"][m], d["force_ref"][m], None if law is None else law[m]),
                    "hysteresis": h,
                }
            )
        files.append(
            {
                "path": str(path),
                "tracking": tracking(f, r, None if law is None else law[keep]),
                "force": fit(x, f),
                "force_ref": fit(x, r),
                "hyst": per_cycle,
            }
        )
        for key, arr in (("force", f), ("force_ref", r), ("x", x)):
            pooled[key].append(arr)
        pooled["hyst"].extend(per_cycle)
    F, R, X = (np.concatenate(pooled[k]) for k in ("force", "force_ref", "x"))
    areas = [h["loop_area_an"] for h in pooled["hyst"]]
    # rmse_law_n pooled only when every file has force_ref_law (every figure over the same samples)
    LAW = None if any(a is None for a in pooled["law"]) else np.concatenate(pooled["law"])
    return {
        "tracking": tracking(F, R, LAW),
        "force": fit(X, F),
        "force_ref": fit(X, R),
        "loop_area_an_mean": float(np.mean(areas)),
        "loop_area_an_sd": float(np.std(areas, ddof=1)),
        "max_branch_gap_a": float(np.mean([h["max_branch_gap_a"] for h in pooled["hyst"]])),
        "branch_ratio": pooled_ratio(pooled["hyst"]),
        "files": files,
        "cycles": cycles,
    }


# --- the comparison -----------------------------------------------------------------------------


def close(got: Any, expected: Any) -> None:
    if isinstance(expected, dict):  # a missing figure (None) must be missing on both sides
        assert got.keys() == expected.keys()
        assert {k for k, v in got.items() if v is None} == {k for k, v in expected.items() if v is None}
        got = {k: v for k, v in got.items() if v is not None}
        expected = {k: v for k, v in expected.items() if v is not None}
    assert got == pytest.approx(expected, rel=RTOL, abs=1e-12)


def analyze_json(paths: list[Path]) -> dict[str, Any]:
    res = runner.invoke(app, ["analyze", "--json", *map(str, paths)])
    assert res.exit_code == 0, res.stderr
    doc: dict[str, Any] = json.loads(res.stdout)  # stdout holds the JSON document only
    assert doc["schema"] == "exo-analysis/1"
    return doc


def check(doc: dict[str, Any], ref: dict[str, Any], n_files: int) -> None:
    pooled = doc["pooled"]
    close(pooled["tracking"], ref["tracking"])
    for which in ("force", "force_ref"):
        close(pooled["linearity"][which], ref[which])
    close(pooled["linearity"]["slope_ratio"], ref["force"]["slope_n"] / ref["force_ref"]["slope_n"])
    close(pooled["linearity"]["slope_deviation_pct"], (ref["force"]["slope_n"] - 200) / 2)
    for key in ("loop_area_an_mean", "loop_area_an_sd", "max_branch_gap_a", "branch_ratio"):
        close(pooled["hysteresis"][key], ref[key])
    assert len(doc["files"]) == n_files and not doc["problems"]
    for got, exp in zip(doc["files"], ref["files"], strict=True):
        assert got["path"] == exp["path"]
        close(got["tracking"], exp["tracking"])
        close(got["linearity"]["force"], exp["force"])
        close(got["linearity"]["force_ref"], exp["force_ref"])
        assert got["complete_cycles"] == len(exp["hyst"])
    assert [(c["path"], c["cycle"]) for c in doc["cycles"]] == [(c["path"], c["cycle"]) for c in ref["cycles"]]
    for got, exp in zip(doc["cycles"], ref["cycles"], strict=True):
        close(got["tracking"], exp["tracking"])
        for key in ("loop_area_an", "max_branch_gap_a", "branch_ratio"):
            close(got["hysteresis"][key], exp["hysteresis"][key])
        assert got["hysteresis"]["higher_branch"] == exp["hysteresis"]["higher_branch"]


def test_analyze_json_matches_independent_computation(synthetic_files: list[Path]) -> None:
    doc = analyze_json(synthetic_files)
    check(doc, independent(synthetic_files), 3)
    # the synthetic current is higher while loading (friction_mu > 0): the metric must see it
    assert doc["pooled"]["hysteresis"]["higher_branch"] == "loading"
    assert set(doc["by_mode"]) == {"closed-loop", "open-loop"}
    close(doc["by_mode"]["open-loop"]["tracking"], independent(synthetic_files[2:])["tracking"])


def test_analyze_json_on_simulated_trials(sim_session: dict[str, list[Path]]) -> None:
    """The simulator's files (conftest ``sim_session``), complete ones only (an open-loop trial
    may end in a safety stop: that case has its own test)."""
    paths = [p for p in sim_session["closed-loop"]]
    with h5py.File(paths[0], "r") as f:
        assert f.attrs["plant"] == "sim"
    check(analyze_json(paths), independent(paths), len(paths))


def test_numba_engine_matches_independent_computation(synthetic_files: list[Path]) -> None:
    """Batches of >= 8 files use the compiled kernels: the same comparison through them."""
    from exo_cli.analysis import analyze_files

    check(analyze_files(synthetic_files, engine="numba"), independent(synthetic_files), 3)


def flatten(node: Any, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    if isinstance(node, dict):
        for key, val in node.items():
            out.update(flatten(val, f"{prefix}.{key}"))
    elif isinstance(node, list):
        for i, val in enumerate(node):
            out.update(flatten(val, f"{prefix}[{i}]"))
    else:
        out[prefix] = node
    return out


def test_engines_agree_with_a_short_cycle(tmp_path: Path) -> None:
    """numpy and numba engines give the same document, also for a cycle shorter than the
    smoothing window (the kernel hands it back to numpy)."""
    from exo_cli.analysis import analyze_files

    path = write_synthetic_trial(tmp_path / "s.h5", SyntheticSpec(cycles=3, seed=9))
    with h5py.File(path, "r+") as f:
        cyc = f["signals"]["cycle"]
        c = cyc[()]
        c[np.flatnonzero(c == 2)[60:]] = -1  # cycle 2 keeps 60 samples (< 101)
        cyc[...] = c
    a = flatten(analyze_files([path], engine="numpy"))
    b = flatten(analyze_files([path], engine="numba"))
    assert a[".cycles[2].samples"] == 60 and a[".cycles[2].hysteresis.bins_used"] > 0
    assert a.keys() == b.keys()
    for key, value in a.items():
        if isinstance(value, float):
            assert b[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
        else:
            assert b[key] == value, key


def test_folder_argument_expands_to_sorted_h5_files(synthetic_files: list[Path]) -> None:
    doc = analyze_json([synthetic_files[0].parent])
    assert [f["path"] for f in doc["files"]] == [str(p) for p in sorted(synthetic_files)]
