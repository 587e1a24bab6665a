"""exo identify and exo replay: bad input (one sentence, exit 2, what can still be done), the
replay file, and a fast recovery check (the heavy one is tests/twin/test_recovery.py)."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.plant.sim.faults import SimFault
from exo_cli.protocol import load_protocol
from exo_cli.run.session import SessionOptions, run_session
from exo_cli.twin.identify import Identified, identify, load_cell_noise, split_cycles, true_lumped
from exo_cli.twin.plantfile import load_plant_file
from exo_cli.twin.recovery import strip
from exo_cli.twin.replay import load_recording, mean_plant, simulate

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"
runner = CliRunner()
#: reads tests/twin/conftest.py's s1_trial4 and s1_plant4 (session fixtures) with the modules that share them
pytestmark = pytest.mark.xdist_group("twin:S1-4-cycles-seed-2")


def _trial(out: Path, cycles: int, faults: tuple[SimFault, ...] = ()) -> Path:
    proto = load_protocol(PROTOCOL)
    res = run_session(proto, [proto.subject("S1")], SessionOptions(cycles=cycles, out=out, seed=2, faults=faults))
    return res.outcomes[0].path


@pytest.fixture(scope="module")
def trial4(s1_trial4: Path) -> Path:
    """``_trial(out, 4)``: S1, 4 cycles, seed 2 (made once for the modules that read it)."""
    return s1_trial4


@pytest.fixture(scope="module")
def identified4(trial4: Path) -> Identified:
    """``identify([trial4], refine_nfev=0)``, once: three tests read the same identification."""
    return identify([trial4], refine_nfev=0)


#: the safety stop in the fifth cycle of a 6-cycle trial (a 400 N spike at 38 s)
SPIKE = (SimFault("force-spike", at_s=38.0, value=400.0),)


@pytest.fixture(scope="module")
def spiked6(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 6-cycle trial stopped in its fifth cycle, read (never written) by two tests."""
    return _trial(tmp_path_factory.mktemp("spiked"), 6, SPIKE)


@pytest.fixture(scope="module")
def plant_file(s1_plant4: Path) -> Path:
    """``exo identify TRIAL4 --out S1.toml --refine 0`` (exit 0; made once, as ``trial4``)."""
    return s1_plant4


def _run(args: list[str]) -> tuple[int, str]:
    r = runner.invoke(app, args)
    return r.exit_code, r.output


def test_identify_writes_a_valid_plant_file(plant_file: Path, trial4: Path) -> None:
    pf = load_plant_file(plant_file)
    assert pf.sources[0].path == trial4.name
    assert pf.sources[0].cycles_used == (0, 1, 2)  # the last 30 % (one of four) held out
    assert pf.fit.cycles == (3,)
    assert set(pf.fit.twin) == {"motor_current", "motor_velocity", "tracking_error", "force"}
    # what the recordings cannot separate is reported as a split, never with an interval
    assert pf.parameters["cable.mu"].ci95_low is None and pf.parameters["cable.mu"].assumed
    assert pf.lumped["transmission_in"].ci95_low is not None
    pf.sim_params()  # usable as a [plant] table


def test_identify_never_reads_truth_or_plant_values(trial4: Path, identified4: Identified, tmp_path: Path) -> None:
    """The same file stripped of /truth and of the plant values gives the same plant."""
    stripped = tmp_path / "stripped.h5"
    stripped.write_bytes(trial4.read_bytes())
    strip(stripped)
    with h5py.File(stripped, "r") as f:
        assert "truth" not in f and json.loads(f.attrs["config_json"])["plant"] == {}
    a = identified4.lumped_values
    b = identify([stripped], refine_nfev=0).lumped_values
    assert a == pytest.approx(b)


def test_replay_file_aligned_with_replay_of(plant_file: Path, trial4: Path, tmp_path: Path) -> None:
    code, out = _run(["replay", str(trial4), "--plant-params", str(plant_file), "--out", str(tmp_path)])
    assert code == 0, out
    assert "motor_current" in out and "nominal" in out and "wearer's motion: gyro-anchored" in out
    rep = tmp_path / f"{trial4.stem}_replay.h5"
    with h5py.File(rep, "r") as f, h5py.File(trial4, "r") as g:
        assert str(f.attrs["replay_of"]).startswith(trial4.name + " sha256:")
        assert f.attrs["replay_motion"] == "gyro-anchored"  # the file has a rate
        assert f["signals/time"].shape == g["signals/time"].shape
        np.testing.assert_allclose(f["signals/trunk_angle"][()], g["signals/trunk_angle"][()], atol=1e-12)
        np.testing.assert_array_equal(f["signals/cycle"][()], g["signals/cycle"][()])
    # never overwritten without --force
    code, out = _run(["replay", str(trial4), "--plant-params", str(plant_file), "--out", str(tmp_path)])
    assert code != 0 and "exists" in out


def test_recorded_motion_replays_the_true_plant_closely(trial4: Path) -> None:
    """The true plant, replayed on its own recording, tracks it far better than a wrong one: the
    recorded-motion mode drives the wearer from the recording."""
    proto = load_protocol(PROTOCOL)
    rec = load_recording(trial4)
    true = proto.sim_params["S1"]
    from dataclasses import replace

    wrong = replace(true, interface=replace(true.interface, stiffness_scale=2.0))
    sims = simulate(rec, [mean_plant(true), mean_plant(wrong)])
    from exo_cli.twin.replay import fits

    good, bad = (fits(rec.signals, s.signals, rec.complete_cycles()) for s in sims)
    assert good["force"] > 98 and good["motor_velocity"] > 85
    assert good["motor_velocity"] > bad["motor_velocity"] + 10


def test_a_replay_is_the_mean_plant_not_one_more_draw(trial4: Path) -> None:
    """The replayed plant has no per-cycle sheath spread, no load-cell noise and no current noise
    (random, never recorded), and everything else as given: the replayed force and current are
    the twin's prediction, with no noise of their own."""
    from dataclasses import replace

    import numpy as np

    true = load_protocol(PROTOCOL).sim_params["S1"]
    mean = mean_plant(true)
    assert mean.cable.sheath_bend_cycle_variation == 0.0 and mean.load_cell.noise_rms_n == 0.0
    assert mean.drive.current_noise_a == 0.0 < true.drive.current_noise_a
    assert replace(mean, cable=true.cable, load_cell=true.load_cell, drive=true.drive) == true
    assert replace(mean.load_cell, noise_rms_n=true.load_cell.noise_rms_n) == true.load_cell
    assert replace(mean.drive, current_noise_a=true.drive.current_noise_a) == true.drive
    rec = load_recording(trial4)
    sim = simulate(rec, [mean])[0]
    standing = slice(0, rec.tare_ticks)  # standing still, drive off: the tare
    force = np.asarray(sim.signals["force"])[standing]
    assert float(np.ptp(force)) < 0.1  # one count of noise at 0.3 N RMS would spread it over 1 N
    current = np.asarray(sim.signals["motor_current"])[standing]
    assert float(np.ptp(current)) < 1e-3  # 0.01 A RMS of noise would spread it over 0.05 A


def test_fast_recovery(identified4: Identified) -> None:
    """Direct regressions alone: the lumped transmission and the velocity loop's delay come out
    inside their intervals or close, and the twin predicts velocity better than the defaults."""
    res = identified4
    proto = load_protocol(PROTOCOL)
    truth = true_lumped(proto.sim_params["S1"])
    pf = res.plant_file
    for name in ("transmission_in", "transmission_out", "payout_m_per_rad"):
        assert pf.lumped[name].estimate == pytest.approx(truth[name], rel=0.08), name
    assert pf.lumped["round_trip_delay_s"].estimate == pytest.approx(truth["round_trip_delay_s"], abs=5e-4)
    assert 100 - pf.fit.twin["motor_velocity"] < 100 - pf.fit.nominal["motor_velocity"]


def test_load_cell_noise_from_the_spectrum(trial4: Path) -> None:
    """The load cell's noise and filter from the in-trial spectrum with the tare: the nominal
    plant's values (0.3 N, 30 Hz) inside the intervals, and a plant with the noise doubled is
    told apart (its interval excludes the nominal noise)."""
    rec = load_recording(trial4)
    hz, hz_lo, hz_hi, noise, n_lo, n_hi = load_cell_noise(rec, split_cycles(rec).train)
    assert hz_lo <= 30.0 <= hz_hi and n_lo <= 0.3 <= n_hi, (hz, hz_lo, hz_hi, noise, n_lo, n_hi)
    assert n_hi / n_lo < 2.0  # an interval that tells something
    proto = load_protocol(PROTOCOL, {"plant.load_cell.noise_rms_n": 0.6})
    out = trial4.parent / "noisy"
    path = run_session(proto, [proto.subject("S1")], SessionOptions(cycles=4, out=out, seed=2)).outcomes[0].path
    rec2 = load_recording(path)
    _, _, _, noise2, lo2, hi2 = load_cell_noise(rec2, split_cycles(rec2).train)
    assert lo2 <= 0.6 <= hi2 and lo2 > 0.3, (noise2, lo2, hi2)


# --- bad input: one sentence, exit 2, what can still be done ----------------------------------
def _short(d: Path) -> list[str]:
    return ["identify", str(_trial(d, 2)), "--out", str(d / "p.toml")]


def _no_motor_position(d: Path) -> list[str]:
    src = _trial(d, 3)
    old = d / "old.h5"
    old.write_bytes(src.read_bytes())
    with h5py.File(old, "r+") as f:
        del f["signals/motor_position"]
    return ["identify", str(old), "--out", str(d / "p.toml")]


def _aborted(d: Path) -> list[str]:
    # a load-cell spike trips the supervisor in the second cycle: one complete cycle only
    path = _trial(d, 6, (SimFault("force-spike", at_s=13.0, value=400.0),))
    return ["identify", str(path), "--out", str(d / "p.toml")]


def _twice(d: Path) -> list[str]:
    src = _trial(d, 3)
    copy = d / "copy.h5"
    copy.write_bytes(src.read_bytes())
    return ["identify", str(src), str(copy), "--out", str(d / "p.toml")]


def _nan_in_cycle(d: Path) -> list[str]:
    src = _trial(d, 3)
    with h5py.File(src, "r+") as f:
        x = f["signals/motor_position"][()]
        x[5000:5100] = np.nan  # a broken encoder read, in cycle 0
        f["signals/motor_position"][...] = x
    return ["identify", str(src), "--out", str(d / "p.toml")]


def _bad_plant(d: Path, text: str) -> list[str]:
    p = d / "bad.toml"
    p.write_text('schema = "exo-plant/1"\n[plant.cable]\n' + text + "\n")
    return ["replay", str(_trial(d, 1)), "--plant-params", str(p), "--out", str(d / "r")]


CASES = [
    ("too-short", _short, ["2 complete cycle(s), too short to identify", "--cycles"]),
    (
        "no-motor-position",
        _no_motor_position,
        ["motor_position is missing", "written before it was added", "exo analyze"],
    ),
    ("aborted", _aborted, ["aborted", "complete cycle(s)", "at least 3"]),
    ("same-recording-twice", _twice, ["copy.h5", "the same recording as", "give each trial once"]),
    (
        "non-finite-in-a-cycle",
        _nan_in_cycle,
        ["/signals/motor_position has 100 non-finite sample(s) within its complete cycles", "t = 5.000 s"],
    ),
    ("plant-unknown-key", lambda d: _bad_plant(d, "muu = 0.1"), ["bad.toml", "plant.cable.muu is not a known key"]),
    ("plant-out-of-range", lambda d: _bad_plant(d, "mu = 3.0"), ["bad.toml", "plant.cable.mu must be at most 1"]),
]


@pytest.mark.parametrize(("setup", "words"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input(tmp_path: Path, setup: object, words: list[str]) -> None:
    args = setup(tmp_path)  # type: ignore[operator]
    code, out = _run(args)
    assert code == 2, out
    assert "Traceback" not in out
    line = out.strip().splitlines()[-1]
    for w in words:
        assert w in line, (w, line)
    assert not (tmp_path / "p.toml").exists()


def test_recorded_motion_mode_reproduces_the_prescribed_run(trial4: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Fed the true angle (from /truth) and the IMU samples the prescribed run recorded, the
    recorded-motion mode gives back the same trial sample for sample: the mode changes where the
    motion comes from, nothing else."""
    from exo_cli.plant.sim import kernel as K
    from exo_cli.trial.reader import load_trial
    from exo_cli.trial.schema import SIGNALS
    from exo_cli.twin import replay as R

    trial = load_trial(trial4)
    assert trial.truth is not None
    rec = load_recording(trial4)
    n = rec.n
    table = np.zeros((n + 1, K.N_REC))
    table[:n, K.R_TRUE] = trial.truth["trunk_angle"]
    table[n, K.R_TRUE] = table[n - 1, K.R_TRUE]
    raw = rec.signals["trunk_angle"].copy()
    raw[rec.tare_ticks :] += rec.tare_angle_rad
    table[:n, K.R_ANGLE] = raw
    table[:n, K.R_RATE] = rec.signals["trunk_velocity"]
    table[:n, K.R_ACC] = rec.signals["trunk_acceleration"]
    # the prescribed motion's cycle (its sheath bend), from the plant's description
    starts = np.asarray(trial.config["plant"]["motion_starts_s"])
    cyc = np.clip(np.searchsorted(starts, trial.signals["time"], side="right") - 1, 0, starts.size - 2)
    table[:n, K.R_CYCLE] = cyc
    table[n, K.R_CYCLE] = cyc[-1]
    monkeypatch.setattr(R, "motion_table", lambda *_a, **_k: table)
    params = load_protocol(PROTOCOL).sim_params["S1"]
    sim = simulate(rec, [params], seed=2)[0]
    # the file stores each channel rounded to its precision (trial-format.md "Storage"), so the
    # replay's inputs carry that rounding, and where it moves the simulated load cell across one
    # step of its ADC, the force differs by that step: the same trial to one ADC step
    prec = {ch.name: ch.precision for ch in SIGNALS if ch.precision is not None}
    lc = params.load_cell
    lsb_n = 2.0 * lc.full_scale_n / 2.0**lc.resolution_bits
    f_err = np.abs(sim.signals["force"] - rec.signals["force"])
    assert f_err.max() <= lsb_n + prec["force"]
    assert np.mean(f_err <= prec["force"]) > 0.9  # most samples to the stored precision itself
    i_err = np.abs(sim.signals["motor_current"] - rec.signals["motor_current"])
    assert np.mean(i_err <= 1e-3) > 0.9, np.percentile(i_err, [50, 90, 99, 100])


def test_aborted_trial_with_enough_complete_cycles_is_identified(spiked6: Path) -> None:
    """A safety stop in the fifth cycle: the four complete cycles before it are used."""
    path = spiked6
    rec = load_recording(path)
    assert rec.status == "aborted"
    assert rec.complete_cycles() == [0, 1, 2, 3]
    pf = identify([path], refine_nfev=0).plant_file
    assert pf.sources[0].cycles_used == (0, 1, 2) and pf.fit.cycles == (3,)


def test_a_dropout_that_stopped_the_trial_is_held_not_fitted(tmp_path: Path) -> None:
    """A load cell's dropout stops the trial in its fifth cycle: the non-finite tail is held at
    the last finite value (with a warning), so that four complete cycles are still identified."""
    from exo_cli.trial.reader import TrialFileWarning

    path = _trial(tmp_path, 6, (SimFault("force-nan", at_s=38.0),))
    with h5py.File(path, "r") as f:
        assert np.isnan(f["signals/force"][-1])
    with pytest.warns(TrialFileWarning, match="non-finite sample.* after its last complete cycle"):
        res = identify([path], refine_nfev=0)
    assert all(np.isfinite(v) for v in res.lumped_values.values())
    assert res.plant_file.fit.twin["motor_velocity"] > res.plant_file.fit.nominal["motor_velocity"]


def test_the_fits_and_the_held_out_replay_follow_the_gyro_anchored_angle(trial4: Path, identified4: Identified) -> None:
    """Identification's wearer follows the gyro-anchored angle (twin.motion), closer to /truth's
    than the fused one; the fit it reports is the contract's replay, which follows it too."""
    from exo_cli.twin.motion import of_recording
    from exo_cli.twin.replay import corrected_angle, fits, wearer_motion

    rec = load_recording(trial4)
    a = of_recording(rec)
    with h5py.File(trial4, "r") as f:
        true = np.asarray(f["truth/trunk_angle"][()])
    lag = int(round(load_protocol(PROTOCOL).sim_params["S1"].imu.latency_s * rec.rate_hz))
    inside = rec.signals["cycle"][lag:] >= 0
    err_fused = np.sqrt(np.mean((corrected_angle(rec)[lag:] - true[: rec.n - lag])[inside] ** 2))
    err_gyro = np.sqrt(np.mean((a.angle_rad[lag:] - true[: rec.n - lag])[inside] ** 2))
    assert a.used and err_gyro < 0.2 * err_fused
    pf = identified4.plant_file
    assert "gyro-anchored" in pf.notes
    anchored, motion = wearer_motion(rec)
    assert motion == "gyro-anchored"
    np.testing.assert_array_equal(anchored.wearer_angle_rad, a.angle_rad)
    replayed = simulate(anchored, [mean_plant(pf.sim_params())])[0]
    assert fits(rec.signals, replayed.signals, pf.fit.cycles) == pytest.approx(pf.fit.twin)
    measured = simulate(rec, [mean_plant(pf.sim_params())])[0]
    assert fits(rec.signals, measured.signals, pf.fit.cycles) != pytest.approx(pf.fit.twin)


def test_a_trunk_velocity_that_is_not_the_angles_rate_keeps_the_fused_angle(trial4: Path, tmp_path: Path) -> None:
    """A rate written in deg/s (a broken logger): the fits keep the fused angle, the plant file
    and the progress say why, and the trial is still identified (its replay is not worth much:
    the replayed controller's damping term takes the rate as recorded)."""
    bad = tmp_path / "deg.h5"
    bad.write_bytes(trial4.read_bytes())
    with h5py.File(bad, "r+") as f:
        f["signals/trunk_velocity"][...] = np.degrees(f["signals/trunk_velocity"][()])
    said: list[str] = []
    res = identify([bad], refine_nfev=0, progress=said.append)
    assert any("follows the measured angle" in m and "trunk_velocity" in m for m in said)
    assert "deg.h5: the measured angle" in res.plant_file.notes
    assert all(np.isfinite(v) for v in res.lumped_values.values())


def test_an_aborted_trials_last_cycle_keeps_the_fused_angle(spiked6: Path) -> None:
    """The safety stop ends the fifth cycle mid-stoop, not upright: no anchor there, so that cycle
    keeps the fused angle, and the four complete ones are anchored."""
    from exo_cli.twin.motion import of_recording
    from exo_cli.twin.replay import corrected_angle

    rec = load_recording(spiked6)
    a = of_recording(rec)
    cyc = rec.signals["cycle"]
    last = cyc == 4
    assert a.used and a.anchors == 5 and last.any()
    np.testing.assert_array_equal(a.angle_rad[last][1:], corrected_angle(rec)[last][1:])
    assert not np.array_equal(a.angle_rad[cyc == 3], corrected_angle(rec)[cyc == 3])


def test_the_held_viscous_frictions_range_is_in_the_refined_intervals(tmp_path: Path) -> None:
    """Identification holds the motor's viscous friction at nominal (identify.HELD) and adds to
    the refined values' intervals how far either end of its range moves them. A plant with 2.3 x
    the nominal viscous friction: the Coulomb friction, which takes up the rest, comes out high
    (0.0230 N m against 0.0200), and its interval holds the truth. With the former slope at
    nominal, on the log scale, it was [0.0205, 0.0259]: the truth outside."""
    key = "subjects.*.plant.motor.viscous_nm_s_per_rad"
    proto = load_protocol(PROTOCOL, {key: 7e-4})
    path = run_session(proto, [proto.subject("S1")], SessionOptions(cycles=5, out=tmp_path, seed=2)).outcomes[0].path
    strip(path)
    pf = identify([path]).plant_file
    true = proto.sim_params["S1"]
    assert true.motor.viscous_nm_s_per_rad == pytest.approx(7e-4)
    c = pf.identifiable()["motor.coulomb_nm"]
    assert c.ci95_low is not None and c.ci95_high is not None
    assert c.estimate > 1.1 * true.motor.coulomb_nm  # the bias the interval must hold
    assert c.ci95_low <= true.motor.coulomb_nm <= c.ci95_high, (c.estimate, c.ci95_low, c.ci95_high)
    truth = true_lumped(true)
    for k in ("transmission_in", "transmission_out"):
        v = pf.lumped[k]
        assert v.ci95_low is not None and v.ci95_high is not None
        assert v.ci95_low <= truth[k] <= v.ci95_high, (k, v)
