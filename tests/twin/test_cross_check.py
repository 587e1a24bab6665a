"""twin.cross_check: the load-cell cross-check's bounds a twin supports, written by ``exo tune``,
and the stop they give on a drifting load cell (the true cable force under the 300 N limit,
where the nameplate's bounds let it past)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.plant.sim.faults import SimFault
from exo_cli.protocol import load_protocol
from exo_cli.protocol.schema import SafetyConfig
from exo_cli.run.session import SessionOptions, run_session
from exo_cli.trial.reader import Trial, load_trial
from exo_cli.twin.cross_check import cross_check_bounds
from exo_cli.twin.plantfile import Lumped, PlantFile, load_plant_file

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"
DISAGREE = "load cell and motor current disagree"
runner = CliRunner()
#: reads tests/twin/conftest.py's s1_plant4 (a session fixture) with the modules that share it
pytestmark = pytest.mark.xdist_group("twin:S1-4-cycles-seed-2")


def _plant_file(t_in: tuple[float, float, float], t_out: tuple[float, float, float], mu: float = 0.1) -> PlantFile:
    return PlantFile(
        plant={"cable": {"mu": mu, "sheath_bend_rad": math.pi, "sheath_bend_cycle_variation": 0.0}},
        lumped={
            "transmission_in": Lumped(t_in[0], t_in[1], t_in[2], "regression", unit="1"),
            "transmission_out": Lumped(t_out[0], t_out[1], t_out[2], "regression", unit="1"),
        },
    )


def test_the_bounds_are_the_intervals_widened_by_plant_mds_per_cycle_spread() -> None:
    pf = _plant_file((1.5, 1.45, 1.55), (0.63, 0.61, 0.65))
    b = cross_check_bounds(pf, SafetyConfig())
    assert b is not None
    spread = math.exp(0.1 * math.pi * 0.2)  # mu Theta x plant.md's +-20 % (the twin holds it at 0)
    assert b.spread == pytest.approx(spread)
    assert b.gain_max == pytest.approx(1.55 * spread)
    assert b.gain_min == pytest.approx(0.61 / spread)
    assert b.ratio_min == pytest.approx(1 / b.gain_max) and b.ratio_max == pytest.approx(1 / b.gain_min)


def test_the_bounds_never_loosen_the_protocols() -> None:
    safety = SafetyConfig(force_current_gain_max=1.4, force_current_gain_min=0.7, force_current_ratio_min=0.8)
    b = cross_check_bounds(_plant_file((1.5, 1.45, 1.55), (0.63, 0.61, 0.65)), safety)
    assert b is not None
    assert b.gain_max == 1.4 and b.gain_min == 0.7 and b.ratio_min == 0.8
    assert b.ratio_max == pytest.approx(1 / 0.7)


@pytest.mark.parametrize(
    "pf",
    [
        PlantFile(plant={}),  # a hand-written plant file: no lumped quantities
        _plant_file((1.5, None, None), (0.63, 0.61, 0.65)),  # type: ignore[arg-type]  # told without an interval
        _plant_file((0.9, 0.8, 0.95), (0.63, 0.61, 0.65)),  # reeling in cannot gain force: nonsense
    ],
    ids=["no lumped", "no interval", "nonsense"],
)
def test_without_both_intervals_the_protocols_bounds_stay(pf: PlantFile) -> None:
    assert cross_check_bounds(pf, SafetyConfig()) is None


@pytest.fixture(scope="module")
def tuned(tmp_path_factory: pytest.TempPathFactory, s1_plant4: Path) -> Path:
    """S1's twin from a 4-cycle trial (direct regressions: conftest's s1_plant4, ``exo identify
    --refine 0``), and ``exo tune``'s copy of the protocol."""
    tmp = tmp_path_factory.mktemp("xc")
    proto = load_protocol(PROTOCOL)
    plant = s1_plant4
    out = tmp / "tuned.toml"
    r = runner.invoke(app, ["tune", "--plant-params", str(plant), "--protocol", str(PROTOCOL), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "load-cell cross-check" in r.output and "[safety] cross-check bounds" in r.output
    b = cross_check_bounds(load_plant_file(plant), proto.body.safety)
    assert b is not None
    s = load_protocol(out).body.safety
    assert s.force_current_gain_max == pytest.approx(b.gain_max, rel=1e-3)
    assert s.force_current_gain_min == pytest.approx(b.gain_min, rel=1e-3)
    assert s.force_current_ratio_min == pytest.approx(b.ratio_min, rel=1e-3)
    assert s.force_current_ratio_max == pytest.approx(b.ratio_max, rel=1e-3)
    # nothing else of [safety] changed
    narrowed = {f"force_current_{k}": getattr(s, f"force_current_{k}") for k in ("gain_max", "gain_min")}
    narrowed |= {f"force_current_{k}": getattr(s, f"force_current_{k}") for k in ("ratio_min", "ratio_max")}
    assert replace(proto.body.safety, **narrowed) == s
    return out


def _drift_trial(protocol: Path, out: Path, cycles: int = 2, fault: bool = True) -> Trial:
    proto = load_protocol(protocol)
    faults = [SimFault(kind="load-cell-drift", at_s=5.0, value=-150.0)] if fault else []
    res = run_session(proto, [proto.subject("S1")], SessionOptions(cycles=cycles, out=out, seed=7, faults=faults))
    return load_trial(res.outcomes[0].path)


def _true_force_until_stop(trial: Trial) -> tuple[float, float]:
    """(stop time, the largest true cable force at the exo end up to it)."""
    stop = next(e for e in trial.events if e.kind != "tare")
    assert trial.truth is not None
    t = trial.signals["time"]
    return stop.time_s, float(np.max(trial.truth["tension_exo"][t <= stop.time_s]))


def test_a_drifting_load_cell_is_stopped_under_the_force_limit(tuned: Path, tmp_path: Path) -> None:
    """A load cell drifting down at 150 N/s from 5 s, near the peak force: with the nameplate's
    bounds the true force passes the 300 N the supervisor judges on the measured force; with the
    twin's it is stopped sooner and under it. The stop: reason recorded, mode 0, torque gone."""
    limit = load_protocol(PROTOCOL).body.safety.max_force_n
    before = _drift_trial(PROTOCOL, tmp_path / "nameplate")
    after = _drift_trial(tuned, tmp_path / "twin")
    for trial in (before, after):
        assert trial.status == "aborted" and DISAGREE in trial.attrs["abort_reason"]
    t_before, f_before = _true_force_until_stop(before)
    t_after, f_after = _true_force_until_stop(after)
    assert f_before > limit  # the gap the twin's bounds close
    assert f_after < limit and t_after < t_before and t_after - 5.0 < 1.0
    sig = after.signals
    stopped = sig["time"] >= t_after - 1e-9
    assert np.all(sig["drive_mode"][stopped] == 0)
    assert after.truth is not None
    assert np.all(np.abs(after.truth["motor_torque"][sig["time"] > t_after + 0.01]) < 1e-3)


def test_the_twins_bounds_let_a_healthy_trial_run(tuned: Path, tmp_path: Path) -> None:
    trial = _drift_trial(tuned, tmp_path, cycles=4, fault=False)
    assert trial.status == "complete", trial.attrs.get("abort_reason")
