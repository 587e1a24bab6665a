"""The bench figures: drawn for bench trials with the numbers of the analysis, skipped for stoop
trials, and ``--plant-params`` refused for a bad file."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.protocol import load_protocol
from exo_cli.run.session import SessionOptions, run_session

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bench_files(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    out = tmp_path_factory.mktemp("bench")
    files = []
    for name, overrides in (
        (
            "bench-chirp.toml",
            {"timing.flexion_s": 10.0, "timing.extension_s": 10.0, "controller.reference.f_start_hz": 0.3},
        ),
        ("bench-steps.toml", {"timing.cycles": 2}),
    ):
        proto = load_protocol(ROOT / "protocols" / name, overrides)
        res = run_session(proto, [proto.subjects[0]], SessionOptions(out=out))
        files.append(res.outcomes[0].path)
    return files


def test_bench_figures_are_drawn(bench_files: list[Path], tmp_path: Path) -> None:
    res = CliRunner().invoke(
        app,
        [
            "plot-figures",
            *map(str, bench_files),
            "--only",
            "bench_bode,bench_steps",
            "-f",
            "png,svg",
            "-o",
            str(tmp_path),
        ],
    )
    assert res.exit_code == 0, res.output
    for name in ("bench_bode", "bench_steps"):
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000
    svg = (tmp_path / "bench_bode.svg").read_text(encoding="utf-8")
    analysis = CliRunner().invoke(app, ["analyze", str(bench_files[0]), "--json"])
    import json

    bw = json.loads(analysis.output)["bench"]["frequency_response"]["bandwidth_hz"]
    assert f"bandwidth {bw:.2f} Hz" in svg  # the number on the figure is the analysis's
    assert "designed loop (exo tune" in svg and "simulated plant" in svg  # the predictions overlaid
    steps_svg = tmp_path / "bench_steps.png"
    assert steps_svg.exists()


def test_bench_figures_skip_stoop_trials(tmp_path: Path) -> None:
    proto = load_protocol(ROOT / "protocols" / "stoop-8s.toml")
    res = run_session(proto, [proto.subject("S1")], SessionOptions(out=tmp_path / "t", cycles=1))
    out = CliRunner().invoke(
        app, ["plot-figures", str(res.outcomes[0].path), "--only", "bench_bode", "-f", "png", "-o", str(tmp_path / "f")]
    )
    assert out.exit_code == 0 and "skipped bench_bode" in out.output
    assert not (tmp_path / "f" / "bench_bode.png").exists()


def test_bad_plant_params_file_is_refused(bench_files: list[Path], tmp_path: Path) -> None:
    bad = tmp_path / "plant.toml"
    bad.write_text("schema = 'nope'\n", encoding="utf-8")
    res = CliRunner().invoke(
        app,
        [
            "plot-figures",
            str(bench_files[0]),
            "--only",
            "bench_bode",
            "-f",
            "png",
            "-o",
            str(tmp_path / "f"),
            "--plant-params",
            str(bad),
        ],
    )
    assert res.exit_code == 2 and str(bad) in res.output and "Traceback" not in res.output


def test_plant_params_file_predicts_from_it(bench_files: list[Path], tmp_path: Path) -> None:
    """An identified plant file with a stiffer interface: the prediction drawn is from it (its
    name in the legend) and it differs from the simulated plant's own."""
    import numpy as np

    from exo_cli.analysis.bench_predict import predict
    from exo_cli.trial.reader import load_trial
    from exo_cli.twin.plantfile import PlantFile, write_plant_file

    path = write_plant_file(tmp_path / "identified.toml", PlantFile(plant={"interface": {"stiffness_scale": 2.0}}))
    res = CliRunner().invoke(
        app,
        [
            "plot-figures",
            str(bench_files[0]),
            "--only",
            "bench_bode",
            "-f",
            "svg",
            "-o",
            str(tmp_path / "f"),
            "--plant-params",
            str(path),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "identified plant (identified.toml)" in (tmp_path / "f" / "bench_bode.svg").read_text(encoding="utf-8")
    trial = load_trial(bench_files[0])
    f = np.array([0.5, 2.0, 5.0])
    own = next(p for p in predict(trial, f, np.zeros(2)) if p.source == "plant")
    ident = next(p for p in predict(trial, f, np.zeros(2), path) if p.source == "plant")
    assert np.abs(ident.h[2]) > np.abs(own.h[2]) * 1.2  # a stiffer wearer: a faster loop
