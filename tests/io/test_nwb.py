"""NWB export (issue 16): the file passes the NWB Inspector with no CRITICAL or
BEST_PRACTICE_VIOLATION message, and holds the units, the subject code, the start time, the
cycles and the events."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app

pynwb = pytest.importorskip("pynwb", reason="pynwb is not installed (pip install '.[nwb]' or '.[test]')")
nwbinspector = pytest.importorskip("nwbinspector", reason="nwbinspector is not installed (pip install '.[test]')")


@pytest.fixture(scope="module")
def nwb_file(sim_trial: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("nwb") / "t.nwb"
    res = CliRunner().invoke(app, ["export", str(sim_trial), "--format", "nwb", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out


def test_nwbinspector_finds_nothing_critical(nwb_file: Path) -> None:
    from nwbinspector import Importance, inspect_nwbfile

    messages = list(inspect_nwbfile(nwbfile_path=str(nwb_file)))
    bad = [m for m in messages if m.importance in (Importance.CRITICAL, Importance.BEST_PRACTICE_VIOLATION)]
    assert not bad, [f"{m.importance.name}: {m.check_function_name}: {m.message}" for m in bad]
    assert all(m.importance == Importance.BEST_PRACTICE_SUGGESTION for m in messages if hasattr(m, "importance"))


def test_nwb_content(nwb_file: Path, sim_trial: Path) -> None:
    from exo_cli.trial.reader import load_trial

    trial = load_trial(sim_trial)
    with pynwb.NWBHDF5IO(str(nwb_file), "r") as io:
        nwb = io.read()
        force = nwb.acquisition["force"]
        assert force.unit == "N" and force.rate == 1000.0
        assert force.data.shape == (trial.n_samples,)
        assert nwb.acquisition["trunk_angle"].unit == "rad"
        assert nwb.processing["truth"]["truth_tension_exo"].unit == "N"
        assert nwb.subject.subject_id == "S1"
        start = datetime.fromisoformat(str(trial.attrs["created_utc"]).replace("Z", "+00:00"))
        assert nwb.session_start_time == start
        trials = nwb.trials.to_dataframe()
        assert list(trials["cycle"]) == [0, 1, 2]
        events = nwb.intervals["events"].to_dataframe()
        assert list(events["kind"]) == [e.kind for e in trial.events]
        assert list(events["tick"]) == [e.tick for e in trial.events]


def test_missing_pynwb_is_one_sentence(sim_trial: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "pynwb", None)  # import pynwb now raises ModuleNotFoundError
    res = CliRunner().invoke(app, ["export", str(sim_trial), "-f", "nwb", "--out", str(tmp_path / "x.nwb")])
    assert res.exit_code == 2
    assert 'pip install ".[nwb]"' in res.output and "Traceback" not in res.output
    assert not list(tmp_path.iterdir())


def test_rig_like_trial_with_jittery_time(tmp_path: Path) -> None:
    """Time stamps that are not uniform go in as timestamps (shared); /timing as a module."""
    import numpy as np
    from nwbinspector import Importance, inspect_nwbfile

    from exo_cli.analysis.synthetic import SyntheticSpec, synthetic_attrs, synthetic_signals
    from exo_cli.trial.writer import write_trial_file

    spec = SyntheticSpec(cycles=2)
    sig = synthetic_signals(spec)
    n = sig["time"].size
    sig["time"] = sig["time"] + np.random.default_rng(0).uniform(0.0, 2e-4, n)
    sig["time"][0] = 0.0
    timing = {"period": np.r_[np.nan, np.diff(sig["time"])], "compute": np.full(n, 1e-4), "lateness": np.zeros(n)}
    trial = write_trial_file(
        tmp_path / "rig.h5",
        synthetic_attrs(spec, plant="rig", seed=-1),
        sig,
        timing=timing,
        events=[(3.0, 3000, "dropout", "IMU frame late"), (5.0, 5000, "interrupt", "Ctrl-C")],
    )
    out = tmp_path / "rig.nwb"
    res = CliRunner().invoke(
        app, ["export", str(trial), "-f", "nwb", "--out", str(out), "--subject-age", "P34Y", "--subject-sex", "F"]
    )
    assert res.exit_code == 0, res.output
    bad = [
        m
        for m in inspect_nwbfile(nwbfile_path=str(out))
        if m.importance in (Importance.CRITICAL, Importance.BEST_PRACTICE_VIOLATION)
    ]
    assert not bad, [m.message for m in bad]
    with pynwb.NWBHDF5IO(str(out), "r") as io:
        nwb = io.read()
        force = nwb.acquisition["force"]
        assert force.rate is None
        np.testing.assert_array_equal(force.timestamps[:], sig["time"])
        assert nwb.processing["timing"]["timing_period"].unit == "s"
        assert nwb.subject.age == "P34Y" and nwb.subject.sex == "F"
        assert len(nwb.intervals["events"]) == 2


def test_bad_subject_age_is_refused(sim_trial: Path, tmp_path: Path) -> None:
    res = CliRunner().invoke(
        app, ["export", str(sim_trial), "-f", "nwb", "--out", str(tmp_path / "x.nwb"), "--subject-age", "34"]
    )
    assert res.exit_code == 2 and "--subject-age must be an ISO 8601 duration" in res.output
    assert not list(tmp_path.iterdir())
