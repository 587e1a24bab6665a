"""Bench experiments on the simulated plant: the measured closed-loop response of the chirp
protocol against the loop model on the same plant's parameters (within 1 dB and 10 deg up to the
bandwidth), the bandwidth for the protocol's gains and for gains x0.5 and x2, the steps protocol
against the model's step, and ``exo analyze``'s table and JSON on such trials."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from exo_cli.analysis.bench import (
    FrequencyResponse,
    analyze_bench,
    bandwidth_metrics,
    excited_band,
    response_from_spectra,
)
from exo_cli.analysis.bench_predict import predict
from exo_cli.analysis.report import analyze_trials
from exo_cli.cli.main import app
from exo_cli.protocol import load_protocol
from exo_cli.run.session import SessionOptions, run_session
from exo_cli.trial.reader import Trial, load_trial

ROOT = Path(__file__).resolve().parents[2]
CHIRP = ROOT / "protocols" / "bench-chirp.toml"
STEPS = ROOT / "protocols" / "bench-steps.toml"


def run(protocol: Path, out: Path, scale: float = 1.0) -> Trial:
    base = load_protocol(protocol).body.controller.pid
    overrides = {
        "controller.pid.kp_rad_s_per_n": base.kp_rad_s_per_n * scale,
        "controller.pid.ki_rad_s2_per_n": base.ki_rad_s2_per_n * scale,
    }
    proto = load_protocol(protocol, overrides if scale != 1.0 else None)
    res = run_session(proto, [proto.subjects[0]], SessionOptions(out=out, seed=0))
    trial = load_trial(res.outcomes[0].path)
    assert trial.status == "complete"
    return trial


@pytest.fixture(scope="module")
def chirps(tmp_path_factory: pytest.TempPathFactory) -> dict[float, Trial]:
    out = tmp_path_factory.mktemp("chirp")
    return {s: run(CHIRP, out / f"x{s:g}", s) for s in (0.5, 1.0, 2.0)}


@pytest.fixture(scope="module")
def steps_trial(tmp_path_factory: pytest.TempPathFactory) -> Trial:
    return run(STEPS, tmp_path_factory.mktemp("steps"))


def measured(trial: Trial) -> FrequencyResponse:
    s = trial.signals
    bench = analyze_bench("chirp", s, s["cycle"] >= 0, 1000.0, excited_band(trial.attrs["config_json"]))
    assert bench.spectra is not None
    return response_from_spectra(bench.spectra, bench.band_hz)


def model_metrics(trial: Trial, fr: FrequencyResponse) -> dict[str, Any]:
    """The loop model's metrics by the same definition, on the measured counted frequencies."""
    f = fr.freq_hz[fr.counted]
    (plant,) = [p for p in predict(trial, f, np.linspace(0, 1, 2)) if p.source == "plant"]
    ones = np.ones(f.size)
    return bandwidth_metrics(FrequencyResponse(f, plant.h, ones, ones.astype(bool), 0, 0))


def test_measured_response_matches_the_loop_model_up_to_the_bandwidth(chirps: dict[float, Trial]) -> None:
    trial = chirps[1.0]
    fr = measured(trial)
    m = bandwidth_metrics(fr)
    bw = m["bandwidth_hz"]
    assert bw is not None and fr.segments >= 8
    f, h = fr.freq_hz[fr.counted], fr.h[fr.counted]
    (plant,) = [p for p in predict(trial, f, np.linspace(0, 1, 2)) if p.source == "plant"]
    up_to = f <= bw
    ratio = h[up_to] / plant.h[up_to]
    d_db = np.abs(20 * np.log10(np.abs(ratio)))
    d_deg = np.abs(np.degrees(np.angle(ratio)))
    print(
        f"bandwidth {bw:.2f} Hz; up to it, max |dB| {d_db.max():.2f}, max |deg| {d_deg.max():.1f} "
        f"over {up_to.sum()} frequencies"
    )
    assert up_to.sum() >= 10
    assert d_db.max() <= 1.0
    assert d_deg.max() <= 10.0
    # and the metrics by the same definition agree
    pm = model_metrics(trial, fr)
    assert bw == pytest.approx(pm["bandwidth_hz"], rel=0.1)
    assert m["phase_at_bandwidth_deg"] == pytest.approx(pm["phase_at_bandwidth_deg"], abs=10.0)


def test_bandwidth_for_the_protocol_gains_and_x05_x2(chirps: dict[float, Trial]) -> None:
    rows = {}
    for scale, trial in chirps.items():
        fr = measured(trial)
        rows[scale] = (bandwidth_metrics(fr)["bandwidth_hz"], model_metrics(trial, fr)["bandwidth_hz"])
    for scale, (meas, model) in rows.items():
        print(f"gains x{scale:g}: bandwidth measured {meas:.2f} Hz, loop model {model:.2f} Hz")
    b = [rows[s][0] for s in (0.5, 1.0, 2.0)]
    assert b[0] < b[1] < b[2]  # more gain, a faster loop
    for meas, model in rows.values():
        # the model leaves out the sheath's capstan friction, backlash and Coulomb friction:
        # it overestimates the stiff (x2) loop by up to ~15 %
        assert meas == pytest.approx(model, rel=0.2)


def test_steps_on_the_sim_against_the_model_step(steps_trial: Trial) -> None:
    doc = analyze_trials([steps_trial])
    st = doc["bench"]["steps"]
    assert st["count"] == 10 and st["settling_time_s_missing"] == 0
    rate = 1000.0
    t = np.arange(2001) / rate
    (plant,) = [p for p in predict(steps_trial, np.array([1.0]), t) if p.source == "plant"]
    y = plant.step
    overshoot = 100 * (y.max() - 1.0)
    t10 = t[np.argmax(y >= 0.1)]
    t90 = t[np.argmax(y >= 0.9)]
    print(
        f"steps: overshoot {st['overshoot_pct_mean']:.1f} % (model {overshoot:.1f} %), rise "
        f"{st['rise_time_s_mean'] * 1e3:.0f} ms (model {(t90 - t10) * 1e3:.0f} ms), settling "
        f"{st['settling_time_s_mean']:.2f} s, steady-state error {st['steady_state_error_n_mean']:.2f} N"
    )
    assert st["overshoot_pct_mean"] == pytest.approx(overshoot, abs=6.0)
    assert st["rise_time_s_mean"] == pytest.approx(t90 - t10, rel=0.25)
    assert abs(st["steady_state_error_n_mean"]) < 0.5  # the integrator removes it


def test_analyze_prints_and_writes_the_bench_block(chirps: dict[float, Trial], steps_trial: Trial) -> None:
    paths = [str(chirps[1.0].path), str(steps_trial.path)]
    res = CliRunner().invoke(app, ["analyze", *paths, "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    fr = doc["bench"]["frequency_response"]
    assert set(fr) >= {"bandwidth_hz", "phase_at_bandwidth_deg", "peak_db"}
    assert set(doc["bench"]["steps"]) >= {
        f"{k}_{s}"
        for k in ("rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error_n")
        for s in ("mean", "sd")
    }
    kinds = {f["path"]: f["bench"]["kind"] for f in doc["files"]}
    assert sorted(kinds.values()) == ["chirp", "steps"]
    # the pooled numbers are the per-file ones (one file of each kind)
    chirp_file = next(f for f in doc["files"] if f["bench"]["kind"] == "chirp")
    assert chirp_file["bench"]["frequency_response"]["bandwidth_hz"] == fr["bandwidth_hz"]
    assert math.isfinite(fr["bandwidth_hz"])
    table = CliRunner().invoke(app, ["analyze", *paths, "--no-cycles"])
    assert table.exit_code == 0
    assert "Bench experiments" in table.output and "bandwidth_hz" in table.output
    assert f"{fr['bandwidth_hz']:.2f}" in table.output
    assert "overshoot_pct_mean" in table.output


def test_stoop_trials_have_no_bench_block(tmp_path: Path) -> None:
    proto = load_protocol(ROOT / "protocols" / "stoop-8s.toml")
    res = run_session(proto, [proto.subject("S1")], SessionOptions(out=tmp_path, cycles=1))
    doc = analyze_trials([load_trial(res.outcomes[0].path)])
    assert doc["bench"] is None and "bench" not in doc["files"][0]


def test_multisine_gives_the_chirps_bandwidth(chirps: dict[float, Trial], tmp_path: Path) -> None:
    """The same loop excited by a multisine (24 log-spaced harmonics, Schroeder phases) instead
    of the chirp: the same bandwidth within the two estimates' resolution."""
    proto = load_protocol(CHIRP, {"controller.reference.kind": "multisine"})
    res = run_session(proto, [proto.subjects[0]], SessionOptions(out=tmp_path, seed=0))
    ms = analyze_trials([load_trial(res.outcomes[0].path)])["bench"]["frequency_response"]
    chirp = analyze_trials([chirps[1.0]])["bench"]["frequency_response"]
    print(f"bandwidth multisine {ms['bandwidth_hz']:.2f} Hz, chirp {chirp['bandwidth_hz']:.2f} Hz")
    assert ms["bandwidth_hz"] == pytest.approx(chirp["bandwidth_hz"], rel=0.15)
