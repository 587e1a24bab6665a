"""Simulated trials with a montage: /streams/emg and /truth/emg_activation in the file, the MVC
protocol never enables the drive, and ``exo analyze`` normalises by the MVC file (or refuses a
wrong one in one sentence, writing nothing)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app

ROOT = Path(__file__).resolve().parents[2]


def test_files_hold_the_stream_and_the_truth(files: dict[str, Path]) -> None:
    with h5py.File(files["stoop"], "r") as f:
        g = f["streams/emg"]
        n = int(f["signals/time"].shape[0])
        assert g["data"].shape == (2 * n, 4) and g["data"].dtype == np.float32
        assert list(g.attrs["channel_labels"]) == ["LT_L1_L", "LT_L1_R", "IL_L3_L", "IL_L3_R"]
        assert g.attrs["nominal_rate_hz"] == 2000.0 and list(g.attrs["sides"])[:2] == ["left", "right"]
        np.testing.assert_allclose(np.diff(g["time"][:5]), 0.0005)
        act = f["truth/emg_activation"][()]
        assert act.shape == (2 * n, 4) and 0 < act.max() <= 1.2
        assert "deflate" in g["data"].attrs["filters"]  # compressed with the file
        cfg = json.loads(f.attrs["config_json"])["emg_simulated"]
    with h5py.File(files["mvc"], "r") as f:
        same = json.loads(f.attrs["config_json"])["emg_simulated"]
    assert cfg["gain_v"] == same["gain_v"] and cfg["subject"] == "S1"  # the seed's gains, any protocol


def test_mvc_protocol_never_enables_the_drive(files: dict[str, Path], emg_trial: Any) -> None:
    with h5py.File(files["mvc"], "r") as f:
        assert f.attrs["status"] == "complete"
        assert np.all(f["signals/drive_mode"][()] == 0)
        assert np.all(f["signals/force_ref"][()] == 0) and np.all(f["signals/velocity_ref"][()] == 0)
        ev = [bytes(e["message"]).decode() for e in f["events"][()]]
        assert any("drive stays disabled" in m for m in ev)
        act = f["truth/emg_activation"][()]
        assert act.max() == pytest.approx(1.0)  # the efforts imply a = 1 (F_e = F_e,mvc)
    # the same protocol as kind "trial" would enable it: the check above can fail
    changes = {"timing.cycles": 1, "timing.extension_s": 2.0, "kind": "trial"}
    out = emg_trial("mvc.toml", "S1", files["mvc"].parent.parent / "trial-kind", **changes)
    with h5py.File(out, "r") as f:
        assert np.any(f["signals/drive_mode"][()] == 1)


def _analyze(*args: str) -> Any:
    return CliRunner().invoke(app, ["analyze", *args])


def test_analyze_normalises_by_mvc_beside_or_given(files: dict[str, Path]) -> None:
    res = _analyze(str(files["stoop"]), "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    emg = doc["files"][0]["emg"]
    assert emg["unit"] == "%MVC" and emg["mvc"]["paths"] == [str(files["mvc"])]
    mean = emg["outcomes"]["LT_L1_L"]["cycle"]["mean_pct_mvc"]["mean"]
    with h5py.File(files["stoop"], "r") as f:  # the truth over the same (in-cycle) samples
        tick = np.searchsorted(f["signals/time"][()], f["streams/emg/time"][()], side="right") - 1
        inside = f["signals/cycle"][()][tick] >= 0
        truth = 100 * f["truth/emg_activation"][()][inside, 0].mean()
    assert 0.85 * truth < mean < 1.02 * truth  # the MVC reference's max-of-means bias reads a little low
    assert "emg" in doc["cycles"][0] and doc["pooled"]["emg"]["subject"] == "S1"
    assert set(emg["channels"]["IL_L3_R"]["quality"]) >= {"flat", "saturated", "mains", "gaps", "clock_offset_jump"}


def test_analyze_without_mvc_says_uv(files: dict[str, Path], tmp_path: Path) -> None:
    alone = tmp_path / files["stoop"].name
    alone.write_bytes(files["stoop"].read_bytes())
    doc = json.loads(_analyze(str(alone), "--json").stdout)
    assert doc["files"][0]["emg"]["unit"] == "uV"
    assert "mean_uv" in doc["files"][0]["emg"]["outcomes"]["LT_L1_L"]["cycle"]
    assert any("EMG outcomes in uV" in n["note"] for n in doc["notes"])


@pytest.mark.parametrize(
    ("which", "words"),
    [
        ("mvc_s2", "an MVC file of subject 'S2', not of the trial's subject 'S1'"),
        ("mvc_three", "lacks the channel(s) IL_L3_R"),
    ],
)
def test_a_wrong_mvc_file_is_one_sentence(files: dict[str, Path], tmp_path: Path, which: str, words: str) -> None:
    csv = tmp_path / "out.csv"
    res = _analyze(str(files["stoop"]), "--mvc", str(files[which]), "--csv", str(csv))
    assert res.exit_code == 2
    lines = [x for x in res.output.splitlines() if x.strip()]
    assert len(lines) == 1 and words in lines[0] and str(files[which]) in lines[0], res.output
    assert not csv.exists()
    res = _analyze(str(files["stoop"]), "--mvc", str(files["stoop"]))
    assert res.exit_code == 2 and "not an MVC trial" in res.output
