"""Round trip (issue 16): a trial exported to MAT (v5, v7.3) and CSV and imported back gives the
same ``exo analyze --json`` metrics (1e-9 relative) and the same samples."""

from __future__ import annotations

import json
import math
from pathlib import Path

import h5py
import numpy as np
import pytest
from io_metrics import metric_values
from typer.testing import CliRunner

from exo_cli.cli.main import app


def analyze_json(path: Path) -> dict[str, object]:
    res = CliRunner().invoke(app, ["analyze", "--json", str(path)])
    assert res.exit_code == 0, res.output
    return dict(json.loads(res.stdout))


@pytest.mark.parametrize(
    ("fmt", "extra", "source"),
    [
        ("mat", ["--mat-version", "5"], "t.mat"),
        ("mat", ["--mat-version", "7.3"], "t.mat"),
        ("csv", [], "t_csv/signals.csv"),
    ],
    ids=["mat-v5", "mat-v7.3", "csv"],
)
def test_export_then_import_keeps_the_metrics(
    sim_trial: Path, tmp_path: Path, fmt: str, extra: list[str], source: str
) -> None:
    out = tmp_path / ("t.mat" if fmt == "mat" else "t_csv")
    res = CliRunner().invoke(app, ["export", str(sim_trial), "--format", fmt, "--out", str(out), "--with-map", *extra])
    assert res.exit_code == 0, res.output
    map_path = tmp_path / "t.map.toml" if fmt == "mat" else out / "import_map.toml"
    back = tmp_path / "back.h5"
    res = CliRunner().invoke(app, ["import", str(tmp_path / source), "--map", str(map_path), "--out", str(back)])
    assert res.exit_code == 0, res.output
    assert "time stamps kept" in res.output

    before, after = metric_values(analyze_json(sim_trial)), metric_values(analyze_json(back))
    assert before.keys() == after.keys()
    numbers = 0
    for key, a in before.items():
        b = after[key]
        if isinstance(a, float) and isinstance(b, float):
            assert math.isclose(a, b, rel_tol=1e-9, abs_tol=0.0), (key, a, b)
            numbers += 1
        else:
            assert a == b, (key, a, b)
    assert numbers > 50

    with h5py.File(sim_trial, "r") as f, h5py.File(back, "r") as g:
        for name in f["signals"]:
            np.testing.assert_array_equal(f["signals"][name][()], g["signals"][name][()], err_msg=name)
            assert g["signals"][name].dtype == f["signals"][name].dtype, name
        assert g.attrs["imported_from"] == Path(source).name
        assert len(g.attrs["imported_sha256"]) == 64
        assert "[signals.force]" in g.attrs["import_map"]
        assert not g.attrs["import_resampled"]
        for key in ("subject", "control_mode", "load_kg", "rate_hz", "created_utc"):
            assert g.attrs[key] == f.attrs[key], key


def test_mat_v5_layout(sim_trial: Path, tmp_path: Path) -> None:
    """A struct per group, units and descriptions as fields, events, root attributes (scipy.io)."""
    import scipy.io

    from exo_cli.trial.reader import load_trial

    out = tmp_path / "t.mat"
    res = CliRunner().invoke(app, ["export", str(sim_trial), "-f", "mat", "--out", str(out)])
    assert res.exit_code == 0 and "MAT v5" in res.output, res.output
    d = scipy.io.loadmat(out, simplify_cells=True)
    trial = load_trial(sim_trial)
    assert d["signals"]["units"]["force"] == "N"
    assert d["signals"]["units"]["trunk_acceleration"] == "rad/s^2"
    assert d["truth"]["units"]["tension_exo"] == "N"
    assert d["signals"]["force"].shape == (trial.n_samples,)
    np.testing.assert_array_equal(d["signals"]["force"], trial.signals["force"])
    assert d["signals"]["cycle"].dtype == np.int32
    assert d["attrs"]["subject"] == "S1" and d["attrs"]["schema"] == "exo-trial/1"
    assert d["events"]["kind"] == trial.events[0].kind  # one event: scipy gives the scalar
    assert d["exo_export"]["source_file"] == sim_trial.name
    assert "tare" in d and "force_offset_n" in d["tare"]


def test_mat_v73_layout(sim_trial: Path, tmp_path: Path) -> None:
    """MATLAB's v7.3 header and class attributes, column vectors stored transposed."""
    out = tmp_path / "t.mat"
    res = CliRunner().invoke(app, ["export", str(sim_trial), "-f", "mat", "--mat-version", "7.3", "--out", str(out)])
    assert res.exit_code == 0, res.output
    head = out.read_bytes()[:128]
    assert head.startswith(b"MATLAB 7.3 MAT-file") and head[-4:] == b"\x00\x02IM"
    with h5py.File(out, "r") as f:
        assert f["signals"].attrs["MATLAB_class"] == b"struct"
        force = f["signals"]["force"]
        assert force.attrs["MATLAB_class"] == b"double" and force.shape[0] == 1
        unit = f["signals"]["units"]["force"]
        assert unit.attrs["MATLAB_class"] == b"char"
        assert bytes(unit[()].ravel().astype(np.uint16).tobytes()).decode("utf-16-le") == "N"
        kind = f[f["events"]["kind"][0, 0]]
        assert kind[()].ravel().astype(np.uint16).tobytes().decode("utf-16-le") == "tare"


def test_csv_layout(sim_trial: Path, tmp_path: Path) -> None:
    """One file per group, a header of names and a row of units."""
    import pandas as pd

    out = tmp_path / "csv"
    res = CliRunner().invoke(app, ["export", str(sim_trial), "-f", "csv", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in out.iterdir()) == ["attrs.csv", "events.csv", "signals.csv", "truth.csv"]
    lines = (out / "signals.csv").read_text().splitlines()[:2]
    names, units = lines[0].split(","), lines[1].split(",")
    assert dict(zip(names, units, strict=True))["force"] == "N"
    assert dict(zip(names, units, strict=True))["trunk_velocity"] == "rad/s"
    attrs = pd.read_csv(out / "attrs.csv", keep_default_na=False)
    assert dict(zip(attrs["name"], attrs["value"], strict=True))["subject"] == "S1"


def test_mat_v5_size_limit_is_checked(sim_trial: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A group beyond v5's 2 GB: --mat-version 5 refuses, auto writes v7.3 (limit lowered here)."""
    import exo_cli.io.exporter as exporter

    monkeypatch.setattr(exporter, "MAT_V5_LIMIT_BYTES", 1000)
    res = CliRunner().invoke(
        app, ["export", str(sim_trial), "-f", "mat", "--mat-version", "5", "--out", str(tmp_path / "a.mat")]
    )
    assert res.exit_code == 2 and "2 GB" in res.output and not (tmp_path / "a.mat").exists()
    res = CliRunner().invoke(app, ["export", str(sim_trial), "-f", "mat", "--out", str(tmp_path / "b.mat")])
    assert res.exit_code == 0 and "MAT v7.3" in res.output
    assert (tmp_path / "b.mat").read_bytes().startswith(b"MATLAB 7.3")


def test_an_aborted_trial_comes_back_aborted(tmp_path: Path) -> None:
    """Status and reason travel in the map; the cut cycle stays out of the analysis."""
    from exo_cli.analysis.synthetic import SyntheticSpec, synthetic_attrs, synthetic_signals
    from exo_cli.trial.writer import write_trial_file

    spec = SyntheticSpec(cycles=3)
    keep = 20_000  # inside the third cycle (1 s lead + 8 s cycles)
    sig = {k: v[:keep] for k, v in synthetic_signals(spec).items()}
    original = write_trial_file(
        tmp_path / "ab.h5",
        synthetic_attrs(spec),
        sig,
        events=[(19.999, keep - 1, "safety-stop", "force limit")],
        status="aborted",
        reason="force limit",
    )
    res = CliRunner().invoke(app, ["export", str(original), "-f", "csv", "--out", str(tmp_path / "c"), "--with-map"])
    assert res.exit_code == 0, res.output
    back = tmp_path / "back.h5"
    res = CliRunner().invoke(
        app,
        [
            "import",
            str(tmp_path / "c" / "signals.csv"),
            "--map",
            str(tmp_path / "c" / "import_map.toml"),
            "--out",
            str(back),
        ],
    )
    assert res.exit_code == 0 and "2 cycles" in res.output, res.output
    with h5py.File(back, "r") as f:
        assert f.attrs["status"] == "aborted" and f.attrs["abort_reason"] == "force limit"
    a, b = analyze_json(original), analyze_json(back)
    assert a["files"][0]["complete_cycles"] == b["files"][0]["complete_cycles"] == 2  # type: ignore[index]
    before, after = metric_values(a), metric_values(b)
    for key, va in before.items():
        vb = after[key]
        if isinstance(va, float) and isinstance(vb, float):
            assert math.isclose(va, vb, rel_tol=1e-9), key
        else:
            assert va == vb, key
