"""exo identify on open-loop trials and on several trials of one subject (issue 12: "closed-loop
and open-loop trials, one or several files"). An open-loop stoop's motor barely turns while it
pays out, so the paying-out branch's regression is not told there and the simulation's
refinement has to find it."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.protocol import load_protocol
from exo_cli.run.session import SessionOptions, run_session
from exo_cli.twin.identify import branch_told, identify, true_lumped
from exo_cli.twin.plantfile import load_plant_file

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"


def _trial(out: Path, mode: str, seed: int) -> Path:
    proto = load_protocol(PROTOCOL)
    opts = SessionOptions(cycles=5, out=out, seed=seed, mode=mode)
    return run_session(proto, [proto.subject("S1")], opts).outcomes[0].path


@pytest.fixture(scope="module")
def open_trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _trial(tmp_path_factory.mktemp("open"), "open-loop", 3)


@pytest.fixture(scope="module")
def closed_trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _trial(tmp_path_factory.mktemp("closed"), "closed-loop", 4)


def test_branch_told() -> None:
    assert branch_told([0.64], [0.63, 0.65, 0.62, 0.66])
    assert not branch_told([-0.03], [0.64, 0.6, 0.7])  # a pooled slope of the wrong sign
    assert not branch_told([0.64], [0.64, -6.9, 0.7])  # a cycle's slope of the wrong sign
    assert not branch_told([0.64], [0.64, float("nan"), float("nan")])  # fewer than 3 cycles
    assert not branch_told([0.64], [0.2, 1.5, 0.3, 1.9])  # spread beyond half the mean
    assert not branch_told([], [0.63, 0.65, 0.62])


def test_open_loop_trial_is_identified(open_trial: Path) -> None:
    """The transmission in both directions comes out of an open-loop trial, the truth inside its
    interval, and the twin predicts the held-out cycle far better than the nominal plant."""
    res = identify([open_trial])
    pf = res.plant_file
    truth = true_lumped(load_protocol(PROTOCOL).sim_params["S1"])
    for name in ("transmission_in", "transmission_out"):
        v = pf.lumped[name]
        assert v.ci95_low is not None and v.ci95_high is not None
        assert v.ci95_low <= truth[name] <= v.ci95_high, (name, v, truth[name])
        assert v.ci95_high - v.ci95_low < 0.2 * v.estimate, (name, v)  # an interval that tells
    for sig in ("motor_current", "force"):
        assert pf.fit.twin[sig] > 90.0, pf.fit.twin
        assert 100 - pf.fit.twin[sig] < 0.5 * (100 - pf.fit.nominal[sig]), (pf.fit.twin, pf.fit.nominal)
    # the drive's velocity loop is not told by a trial that sends no velocity reference
    assert pf.parameters["drive.velocity_bandwidth_hz"].ci95_low is None
    assert "open-loop" in pf.parameters["drive.velocity_bandwidth_hz"].method


def test_one_twin_from_several_trials(open_trial: Path, closed_trial: Path, tmp_path: Path) -> None:
    """exo identify on a closed-loop and an open-loop trial of one subject: one plant file naming
    both sources, the fit of each file printed and their mean."""
    out = tmp_path / "S1.toml"
    r = CliRunner().invoke(app, ["identify", str(closed_trial), str(open_trial), "--out", str(out), "--refine", "2"])
    assert r.exit_code == 0, r.output
    pf = load_plant_file(out)
    assert [s.path for s in pf.sources] == [closed_trial.name, open_trial.name]
    assert closed_trial.name + ":" in r.output and open_trial.name + ":" in r.output
    assert "mean over the 2 files" in r.output
    # the closed-loop file tells the drive's velocity loop
    assert pf.parameters["drive.velocity_bandwidth_hz"].ci95_low is not None
    for sig in ("motor_current", "motor_velocity", "force"):
        assert pf.fit.twin[sig] > pf.fit.nominal[sig], (sig, pf.fit.twin, pf.fit.nominal)
