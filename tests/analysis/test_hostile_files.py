"""Issue #26's two cases and their family: a file that declares more than it holds is refused in
one sentence naming the file and the dataset; non-finite samples inside cycles are counted,
reported per file and per cycle, and their cycles left out of every figure (checked against an
independent computation over the remaining cycles); ``rmse_law_n`` against ``force_ref_law``."""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from exo_cli.analysis.synthetic import SyntheticSpec, write_synthetic_trial
from exo_cli.cli.main import app
from exo_cli.errors import TrialFileError
from exo_cli.trial.reader import TrialFileWarning, load_trial

runner = CliRunner()


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_synthetic_trial(tmp_path_factory.mktemp("good") / "good.h5", SyntheticSpec(cycles=6, seed=4))


def declared_huge(src: Path, dst: Path, status: str | None = None, written: int = 0) -> Path:
    """``src``'s attributes and /signals datasets declaring 10^10 samples each, chunked, with only
    the first ``written`` samples written (the rest never allocated: HDF5 returns fill values)."""
    with h5py.File(src, "r") as g, h5py.File(dst, "w") as f:
        for k, v in g.attrs.items():
            f.attrs[k] = v
        if status:
            f.attrs["status"] = status
        s = f.create_group("signals")
        for name, ds in g["signals"].items():
            d = s.create_dataset(name, shape=(10**10,), maxshape=(None,), chunks=(4096,), dtype=ds.dtype)
            if written:
                d[:written] = ds[:written]
    return dst


def analyze(*paths: Path, json_out: bool = True) -> Any:
    res = runner.invoke(app, ["analyze", *(["--json"] if json_out else []), *map(str, paths)])
    assert "Traceback" not in res.output + res.stderr
    return res


def test_declared_but_never_written_is_one_sentence(good: Path, tmp_path: Path) -> None:
    bad = declared_huge(good, tmp_path / "huge.h5")
    assert bad.stat().st_size < 100_000  # a small file declaring 80 GB per dataset
    res = analyze(bad, json_out=False)
    assert res.exit_code == 1
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith(f"error: {bad}: dataset '/signals/")
    assert "10000000000" in lines[0] and "never written" in lines[0]
    assert res.stdout.strip() == ""  # no empty tables when nothing could be analysed
    with pytest.raises(TrialFileError, match="chunks they need are in the file"):
        load_trial(bad)


def test_crashed_file_with_unwritten_tail_is_cut_not_refused(good: Path, tmp_path: Path) -> None:
    """A running file's datasets beyond their last written chunk: read up to it, with a warning."""
    bad = declared_huge(good, tmp_path / "crashed.h5", status="running", written=20_000)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        trial = load_trial(bad)
    assert any(issubclass(w.category, TrialFileWarning) for w in caught)
    assert 20_000 <= trial.n_samples <= 20_000 + 4096  # the written rows, up to the chunk they end in
    assert trial.warnings


def with_nan(good: Path, dst: Path, name: str, lo: float, hi: float, value: float = np.nan) -> Path:
    shutil.copy(good, dst)
    with h5py.File(dst, "r+") as f:
        a = f["signals"][name][:]
        n = a.size
        a[int(lo * n) : int(hi * n)] = value
        f["signals"][name][:] = a
    return dst


def independent_tracking(path: Path, keep_cycles: list[int]) -> dict[str, float]:
    with h5py.File(path, "r") as f:
        c = f["signals/cycle"][()]
        m = np.isin(c, keep_cycles)
        e = f["signals/force"][()][m] - f["signals/force_ref"][()][m]
    return {"rmse_n": float(np.sqrt(np.mean(e * e))), "max_abs_error_n": float(np.max(np.abs(e)))}


def test_nan_run_is_reported_and_its_cycles_left_out(good: Path, tmp_path: Path) -> None:
    bad = with_nan(good, tmp_path / "nan.h5", "force", 1 / 3, 2 / 3)
    res = analyze(bad)
    assert res.exit_code == 0, res.stderr
    doc = json.loads(res.stdout)
    with h5py.File(bad, "r") as f:
        c, force, t = f["signals/cycle"][()], f["signals/force"][()], f["signals/time"][()]
    inside = c >= 0
    hit = sorted({int(k) for k in np.unique(c[inside & np.isnan(force)])})
    kept = sorted({int(k) for k in np.unique(c[inside])} - set(hit))
    assert hit and kept
    # per file: count and first time of the NaN inside cycles, the dataset named
    (nf,) = doc["files"][0]["non_finite"]
    assert nf["dataset"] == "/signals/force"
    assert nf["count"] == int(np.count_nonzero(np.isnan(force) & np.isin(c, hit)))
    assert nf["first_time_s"] == pytest.approx(float(t[np.flatnonzero(np.isnan(force) & inside)[0]]))
    assert nf["cycles"] == hit
    # per cycle
    assert [e["cycle"] for e in doc["excluded_cycles"]] == hit
    for e in doc["excluded_cycles"]:
        m = (c == e["cycle"]) & np.isnan(force)
        assert e["non_finite"][0]["count"] == int(np.count_nonzero(m))
    # pooled figures over the remaining cycles, all of them, and they say over how many
    pooled = doc["pooled"]
    assert pooled["cycles"] == len(kept) and pooled["cycles_excluded"] == len(hit)
    assert [r["cycle"] for r in doc["cycles"]] == kept
    ref = independent_tracking(bad, kept)
    assert pooled["tracking"]["rmse_n"] == pytest.approx(ref["rmse_n"], rel=1e-9)
    assert pooled["tracking"]["max_abs_error_n"] == pytest.approx(ref["max_abs_error_n"], rel=1e-9)
    for block in (pooled, doc["files"][0]):
        for section in ("tracking", "hysteresis"):
            assert all(v is not None for k, v in block[section].items() if k != "rmse_law_n"), block[section]
        assert block["linearity"]["force"]["slope_n"] is not None
    # the sentence on stderr names the file, the dataset, the count and the first time
    (warning,) = [line for line in res.stderr.splitlines() if "non-finite" in line]
    assert str(bad) in warning and "/signals/force" in warning and str(nf["count"]) in warning
    assert f"over the other {len(kept)} cycles" in warning
    # the terminal table says why the cycles are missing
    table = analyze(bad, json_out=False)
    assert table.exit_code == 0
    assert "left out" in table.stdout and "non-finite" in table.stdout


def test_inf_and_absurd_values_count_too(good: Path, tmp_path: Path) -> None:
    bad = with_nan(good, tmp_path / "inf.h5", "motor_current", 0.5, 0.52, np.inf)
    bad2 = with_nan(good, tmp_path / "big.h5", "trunk_angle", 0.2, 0.21, 1e300)
    for path, kind in ((bad, "inf"), (bad2, "out_of_range")):
        res = analyze(path)
        assert res.exit_code == 0, res.stderr
        doc = json.loads(res.stdout)
        (nf,) = doc["files"][0]["non_finite"]
        assert nf[kind] == nf["count"] > 0
        assert doc["pooled"]["tracking"]["rmse_n"] is not None


def test_nothing_left_to_analyse_is_non_zero(good: Path, tmp_path: Path) -> None:
    bad = with_nan(good, tmp_path / "all.h5", "force_ref", 0.0, 1.0)
    res = analyze(bad, json_out=False)
    assert res.exit_code == 1
    assert f"{bad}: '/signals/force_ref' has" in res.stderr and "no cycle is left to analyse" in res.stderr


def test_rmse_law_n_against_force_ref_law(good: Path, tmp_path: Path) -> None:
    path = tmp_path / "law.h5"
    shutil.copy(good, path)
    with h5py.File(path, "r+") as f:
        ref = f["signals/force_ref"][()]
        law = ref - 8.0 * (ref < 20.0)  # the law below a minimum tension, as the loop holds it
        if "force_ref_law" in f["signals"]:  # new trials write it (NaN when not known)
            del f["signals/force_ref_law"]
        f["signals"].create_dataset("force_ref_law", data=law)
        c, force = f["signals/cycle"][()], f["signals/force"][()]
    doc = json.loads(analyze(path).stdout)
    m = c >= 0
    expected = float(np.sqrt(np.mean((force[m] - law[m]) ** 2)))
    assert doc["pooled"]["tracking"]["rmse_law_n"] == pytest.approx(expected, rel=1e-9)
    assert doc["pooled"]["tracking"]["rmse_law_n"] != pytest.approx(doc["pooled"]["tracking"]["rmse_n"])
    first = doc["cycles"][0]
    mc = c == first["cycle"]
    assert first["tracking"]["rmse_law_n"] == pytest.approx(float(np.sqrt(np.mean((force[mc] - law[mc]) ** 2))))
    # pooled with a file that lacks it: no pooled rmse_law_n (not over the same samples)
    both = json.loads(analyze(path, good).stdout)
    assert both["pooled"]["tracking"]["rmse_law_n"] is None
    assert both["files"][0]["tracking"]["rmse_law_n"] == pytest.approx(expected, rel=1e-9)
    assert json.loads(analyze(good).stdout)["pooled"]["tracking"]["rmse_law_n"] is None


def test_damaged_global_heap_is_refused_not_hung(good: Path, tmp_path: Path) -> None:
    """A zeroed object header in the global heap (where text attributes live) made HDF5 loop
    forever in C code (found by benchmarks/fuzz_readers.py): refused before HDF5 reads it."""
    bad = tmp_path / "heap.h5"
    data = bytearray(good.read_bytes())
    at = data.find(b"GCOL")
    assert at > 0
    data[at + 16 : at + 32] = bytes(16)  # the first object's header: index 0, size 0
    bad.write_bytes(bytes(data))
    with pytest.raises(TrialFileError, match="damaged global heap"):
        load_trial(bad)
    res = analyze(bad, json_out=False)
    assert res.exit_code == 1 and "damaged global heap" in res.stderr
