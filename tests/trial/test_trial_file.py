"""The trial file: every dataset and attribute of design/trial-format.md with its unit, readable
by h5py and h5dump without the toolkit; status, overwrite protection, determinism."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.trial.reader import load_trial
from exo_cli.trial.schema import ROOT_ATTRS, SIGNALS, TRUTH

UNITS = {"s", "rad", "rad/s", "rad/s^2", "N", "A", "1", "m", "N m"}


def test_schema_of_every_file(sim_session: dict[str, list[Path]]) -> None:
    for path in sim_session["closed-loop"]:
        with h5py.File(path, "r") as f:
            for key in ROOT_ATTRS:
                assert key in f.attrs, key
            assert f.attrs["schema"] == "exo-trial/1"
            assert f.attrs["status"] == "complete"
            assert f.attrs["abort_reason"] == ""
            assert f.attrs["plant"] == "sim"
            assert f.attrs["control_mode"] == "closed-loop"
            assert f.attrs["rate_hz"] == 1000.0
            assert f.attrs["load_kg"] == 15.0
            assert f.attrs["seed"] == 0
            assert "[[subjects]]" in f.attrs["protocol_toml"]
            cfg = json.loads(f.attrs["config_json"])
            assert cfg["seed"] == 0 and cfg["protocol"]["timing"]["cycles"] == 3
            assert cfg["plant"]["params"]["cable"]["mu"] == pytest.approx(0.1)
            n = f["signals/time"].shape[0]
            for ch in SIGNALS:
                ds = f[f"signals/{ch.name}"]
                assert ds.dtype == np.dtype(ch.dtype), ch.name
                assert ds.shape == (n,)
                assert ds.attrs["unit"] == ch.unit and ds.attrs["unit"] in UNITS
                assert ds.attrs["description"]
            for ch in TRUTH:
                ds = f[f"truth/{ch.name}"]
                assert ds.shape == (n,) and ds.attrs["unit"] == ch.unit
            for name in ("trunk_angle", "tension_exo", "tension_motor"):
                assert f"truth/{name}" in f
            t = f["signals/time"][()]
            assert np.allclose(np.diff(t), 1e-3)
            cyc = f["signals/cycle"][()]
            assert set(np.unique(cyc)) == {-1, 0, 1, 2}
            ph = f["signals/phase"][()]
            assert set(np.unique(ph)) == {-1, 0, 1}
            assert f["events"].dtype.names == ("time", "tick", "kind", "message")
            assert "trunk_angle_zero_rad" in f["tare"].attrs


def test_true_tension_never_negative(sim_session: dict[str, list[Path]]) -> None:
    for mode in ("closed-loop", "open-loop"):
        for path in sim_session[mode]:
            tr = load_trial(path).truth
            assert tr is not None
            assert tr["tension_exo"].min() >= 0.0
            assert tr["tension_motor"].min() >= 0.0


@pytest.mark.skipif(shutil.which("h5dump") is None, reason="h5dump (hdf5-tools) not installed")
def test_h5dump_reads_the_file(sim_session: dict[str, list[Path]]) -> None:
    path = sim_session["closed-loop"][0]
    header = subprocess.run(["h5dump", "-H", str(path)], capture_output=True, text=True, check=True).stdout
    for ch in SIGNALS:
        assert f'DATASET "{ch.name}"' in header
    data = subprocess.run(
        ["h5dump", "-d", "/signals/force", "-c", "5", "-A", "0", str(path)], capture_output=True, text=True, check=True
    ).stdout
    assert "DATA" in data
    unit = subprocess.run(
        ["h5dump", "-a", "/signals/force/unit", str(path)], capture_output=True, text=True, check=True
    ).stdout
    assert '"N"' in unit


def run(args: list[str]) -> tuple[int, str]:
    res = CliRunner().invoke(app, args)
    return res.exit_code, res.output


def test_run_trial_cli_writes_and_refuses_to_overwrite(protocol_path: Path, tmp_path: Path) -> None:
    args = ["run-trial", str(protocol_path), "--subject", "S2", "--cycles", "1", "--out", str(tmp_path), "--quiet"]
    code, out = run(args)
    assert code == 0, out
    files = list(tmp_path.glob("*.h5"))
    assert len(files) == 1 and "S2" in files[0].name
    assert "RMS tracking error" in out and "% of the" in out
    before = files[0].read_bytes()
    code, out = run(args)
    assert code == 1
    assert "exists" in out and "--force" in out
    assert files[0].read_bytes() == before
    code, out = run([*args, "--force", "--seed", "5"])
    assert code == 0
    assert load_trial(next(tmp_path.glob("*seed5.h5"))).status == "complete"


def test_progress_bar_and_all_subjects(protocol_path: Path, tmp_path: Path) -> None:
    code, out = run(["run-trial", str(protocol_path), "--cycles", "1", "--out", str(tmp_path)])
    assert code == 0, out
    assert len(list(tmp_path.glob("*.h5"))) == 3
    assert "cycle" in out


def test_same_seed_same_signals_other_seed_different(protocol_path: Path, tmp_path: Path) -> None:
    def signals(seed: int, sub: str) -> dict[str, np.ndarray]:
        out = tmp_path / sub
        code, msg = run(
            ["run-trial", str(protocol_path), "-s", "S1", "--cycles", "1", "--seed", str(seed), "--out", str(out), "-q"]
        )
        assert code == 0, msg
        return load_trial(next(out.glob("*.h5"))).signals

    a, b, c = signals(3, "a"), signals(3, "b"), signals(4, "c")
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    assert not np.array_equal(a["force"], c["force"])
    assert not np.array_equal(a["trunk_angle"], c["trunk_angle"])
    # statistically similar: the same protocol, another draw
    ea, ec = a["force"] - a["force_ref"], c["force"] - c["force_ref"]
    assert 0.5 < np.std(ec) / np.std(ea) < 2.0


def test_subject_alone_equals_subject_in_the_batch(protocol_path: Path, tmp_path: Path) -> None:
    run(["run-trial", str(protocol_path), "--cycles", "1", "--out", str(tmp_path / "all"), "-q"])
    run(["run-trial", str(protocol_path), "-s", "S3", "--cycles", "1", "--out", str(tmp_path / "one"), "-q"])
    a = load_trial(next((tmp_path / "all").glob("*S3*.h5"))).signals
    b = load_trial(next((tmp_path / "one").glob("*S3*.h5"))).signals
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
