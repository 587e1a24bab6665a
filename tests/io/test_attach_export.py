"""/streams in ``exo export`` (MAT v5 and v7.3, NWB with the NWB Inspector) and ``exo inspect``."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.trial.schema import SIGNAL_NAMES
from exo_cli.trial.streams import StreamMeta, write_stream
from exo_cli.trial.writer import write_trial_file

EMG = StreamMeta(
    name="emg",
    type="EMG",
    source_id="amp-1",
    nominal_rate_hz=2000.0,
    channel_labels=("LT_L1_L", "IL_L3_R"),
    channel_units=("V", "V"),
    muscles=("longissimus thoracis", "iliocostalis lumborum"),
    sides=("left", "right"),
    levels=("L1", "L3"),
)
PLATE = StreamMeta("force plate", "Force", "fp-7", 0.0, ("Fz", "Mx"), ("N", "N m"))


@pytest.fixture(scope="module")
def trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("streams") / "t.h5"
    n = 3000
    sig = {name: np.zeros(n) for name in SIGNAL_NAMES}
    sig["time"] = np.arange(n) / 1000.0
    sig["cycle"] = np.r_[np.full(500, -1), np.zeros(2000), np.full(500, -1)].astype(np.int32)
    sig["phase"] = np.r_[np.full(500, -1), np.zeros(1000), np.ones(1000), np.full(500, -1)].astype(np.int8)
    attrs = {"subject": "S1", "plant": "rig", "rate_hz": 1000.0, "created_utc": "2026-01-01T00:00:00.000Z"}
    attrs |= {"control_mode": "closed-loop", "load_kg": 15.0, "software_version": "test", "seed": -1}
    attrs |= {"protocol_toml": "", "config_json": "{}"}
    write_trial_file(path, attrs, sig)
    t = np.arange(6000) / 2000.0
    emg = np.column_stack([np.sin(t * 50), np.cos(t * 50)]).astype(np.float32) * 1e-4
    tp = np.sort(np.random.default_rng(0).uniform(0, 3, 200))  # irregular: timestamps
    with h5py.File(path, "r+") as f:
        write_stream(f, EMG, emg, t + 500.0, t, [(500.0, 0.0)], compressed=True)
        write_stream(f, PLATE, np.ones((200, 2)), tp + 500.0, tp, compressed=True)
    return path


def test_nwb_carries_emg_as_electrical_series_and_passes_the_inspector(trial: Path, tmp_path: Path) -> None:
    pynwb = pytest.importorskip("pynwb")
    nwbinspector = pytest.importorskip("nwbinspector")
    out = tmp_path / "t.nwb"
    r = CliRunner().invoke(app, ["export", str(trial), "--format", "nwb", "--out", str(out)])
    assert r.exit_code == 0, r.output
    bad = [
        m
        for m in nwbinspector.inspect_nwbfile(nwbfile_path=str(out))
        if m.importance in (nwbinspector.Importance.CRITICAL, nwbinspector.Importance.BEST_PRACTICE_VIOLATION)
    ]
    assert not bad, [f"{m.check_function_name}: {m.message}" for m in bad]
    with pynwb.NWBHDF5IO(str(out), "r") as io:
        nwb = io.read()
        es = nwb.acquisition["stream_emg"]
        assert type(es).__name__ == "ElectricalSeries" and es.data.shape == (6000, 2) and es.rate == 2000.0
        np.testing.assert_allclose(es.data[:5, 0], np.sin(np.arange(5) / 2000.0 * 50) * 1e-4, rtol=1e-6)
        el = nwb.electrodes.to_dataframe()
        assert list(el["label"]) == ["LT_L1_L", "IL_L3_R"] and list(el["level"]) == ["L1", "L3"]
        assert list(el["muscle"]) == ["longissimus thoracis", "iliocostalis lumborum"]
        fp = nwb.acquisition["stream_force plate"]
        assert type(fp).__name__ == "TimeSeries" and fp.unit == "n.a." and "Fz (N)" in fp.description
        assert fp.timestamps.shape == (200,)


@pytest.mark.parametrize("version", ["5", "7.3"])
def test_mat_carries_the_streams(trial: Path, tmp_path: Path, version: str) -> None:
    out = tmp_path / "t.mat"
    r = CliRunner().invoke(app, ["export", str(trial), "-f", "mat", "--out", str(out), "--mat-version", version])
    assert r.exit_code == 0, r.output
    if version == "5":
        import scipy.io

        s = scipy.io.loadmat(out, simplify_cells=True)["streams"]
        emg, fp = s["emg"], s["force_plate"]
        assert emg["data"].shape == (6000, 2) and emg["data"].dtype == np.float32
        assert list(emg["channel_labels"]) == ["LT_L1_L", "IL_L3_R"] and list(emg["sides"]) == ["left", "right"]
        assert emg["nominal_rate_hz"] == 2000.0 and emg["time"][1] == 0.0005
        assert list(fp["channel_units"]) == ["N", "N m"] and fp["data"].shape == (200, 2)
    else:
        with h5py.File(out) as f:
            assert f["streams/emg/data"].shape == (2, 6000)  # MATLAB's column-major: 6000 x 2 there
            assert f["streams/emg/data"].attrs["MATLAB_class"] == b"single"


def test_inspect_shows_the_streams(trial: Path) -> None:
    r = CliRunner().invoke(app, ["inspect", str(trial)])
    assert r.exit_code == 0, r.output
    assert "/streams/emg: EMG 6000 samples x 2 channels at 2000 Hz" in r.output
    assert "longissimus thoracis left L1" in r.output and "/streams/force plate: Force 200 samples" in r.output
