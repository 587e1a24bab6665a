"""Prescribed bench references (exo_cli.control.reference) and their protocol table: values on the
protocol clock, continuity, limits refused on load, the standing wearer, the controller hook, and
a bench trial's safety stop on the simulated plant."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.control import reference as R
from exo_cli.control.controller import Controller
from exo_cli.errors import ConfigError
from exo_cli.plant.base import C_MODE, C_VELOCITY_REF, S_FORCE, new_commands, new_sensors
from exo_cli.protocol import load_protocol
from exo_cli.protocol.schema import ControllerConfig, ReferenceConfig, SafetyConfig, TimingConfig

ROOT = Path(__file__).resolve().parents[2]
CHIRP = ROOT / "protocols" / "bench-chirp.toml"
STEPS = ROOT / "protocols" / "bench-steps.toml"
TIMING = TimingConfig(cycles=2, flexion_s=5.0, extension_s=5.0, lead_in_s=2.0, tare_s=0.5, ramp_s=1.0, lead_out_s=1.0)


def series(cfg: ReferenceConfig, timing: TimingConfig = TIMING) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(timing.n_ticks) / timing.rate_hz
    return t, R.reference_series(R.pack_reference(cfg, timing), t)


def test_impedance_kind_is_not_prescribed() -> None:
    ref = R.pack_reference(ReferenceConfig(), TIMING)
    assert math.isnan(R.reference_at(3.0, ref))


def test_steps_levels_on_the_protocol_clock() -> None:
    t, r = series(ReferenceConfig(kind="steps", bias_n=80.0, amplitude_n=40.0))
    lead_in = t < 2.0
    assert np.all(r[lead_in] == 40.0)
    # cycle 0: phase 0 (flexion_s) high, phase 1 low; cycle 1 the same
    assert np.all(r[(t >= 2.0) & (t < 7.0)] == 120.0)
    assert np.all(r[(t >= 7.0) & (t < 12.0)] == 40.0)
    assert np.all(r[(t >= 12.0) & (t < 17.0)] == 120.0)
    # lead-out: from the low level down to 0 over min(ramp_s, lead_out_s) = 1 s
    assert R.reference_at(22.0, R.pack_reference(ReferenceConfig(kind="steps"), TIMING)) == pytest.approx(40.0)
    assert R.reference_at(22.5, R.pack_reference(ReferenceConfig(kind="steps"), TIMING)) == pytest.approx(20.0)
    assert r[-1] == pytest.approx(0.0, abs=0.05)


def test_chirp_is_a_log_sweep_continuous_across_cycles() -> None:
    cfg = ReferenceConfig(kind="chirp", bias_n=80.0, amplitude_n=40.0, f_start_hz=0.5, f_stop_hz=20.0)
    t, r = series(cfg)
    ref = R.pack_reference(cfg, TIMING)
    assert r[t < 22.0].min() >= 40.0 - 1e-9 and r.max() <= 120.0 + 1e-9
    # starts at the bias, ends each sweep on a whole number of periods: no jump anywhere
    assert R.reference_at(2.0, ref) == pytest.approx(80.0)
    assert R.reference_at(12.0 - 1e-9, ref) == pytest.approx(80.0, abs=0.05)
    steps = np.abs(np.diff(r[(t >= 1.0) & (t < 22.0)]))
    assert steps.max() < 2 * math.pi * 20.5 * 40.0 / 1000.0 * 1.05  # max slope 2 pi f1 A per tick
    # the stop frequency moved by less than 1 %, and the instantaneous frequency is f0 exp(k w)
    assert ref[R.F_F1] == pytest.approx(20.0, rel=0.01)
    f_inst = R.instantaneous_frequency_hz(ref, np.array([2.0, 4.5, 7.0, 11.99, 12.0]))
    k = math.log(ref[R.F_F1] / 0.5) / 10.0
    assert f_inst == pytest.approx([0.5, 0.5 * math.exp(2.5 * k), 0.5 * math.exp(5 * k), 0.5 * math.exp(9.99 * k), 0.5])
    # zero crossings of r - bias, counted over one sweep, match the integral of f(t)
    w = (t >= 2.0) & (t < 12.0)
    crossings = np.count_nonzero(np.diff(np.signbit(r[w] - 80.0 + 1e-9)))
    turns = 10.0 * (ref[R.F_F1] - 0.5) / math.log(ref[R.F_F1] / 0.5)
    assert crossings == pytest.approx(2 * turns, abs=3)


def test_multisine_peak_spectrum_and_periodicity() -> None:
    cfg = ReferenceConfig(kind="multisine", bias_n=80.0, amplitude_n=40.0, f_start_hz=0.2, f_stop_hz=20.0, tones=16)
    t, r = series(cfg)
    inside = (t >= 2.0) & (t < 22.0)
    x = r[inside] - 80.0
    assert np.abs(x).max() <= 40.0 + 1e-6 and np.abs(x).max() >= 39.0  # scaled to the amplitude
    assert np.allclose(x[:10_000], x[10_000:20_000], atol=1e-9)  # periodic in the cycle
    assert abs(x[0]) < 1.0  # starts near zero: no jump from the bias
    freqs, _ = R.multisine_tones(cfg, 10.0)
    spec = np.abs(np.fft.rfft(x[:10_000]))
    bins = np.round(freqs * 10.0).astype(int)
    assert np.all(spec[bins] > 100 * np.median(spec))  # the energy sits on the tones
    assert np.allclose(spec[bins], spec[bins].mean(), rtol=1e-6)  # flat amplitude


def test_chirp_stop_frequency_closed_form() -> None:
    f1 = R.chirp_stop_hz(0.1, 30.0, 60.0)
    turns = 60.0 * (f1 - 0.1) / math.log(f1 / 0.1)
    assert turns == pytest.approx(round(turns), abs=1e-6)
    assert f1 == pytest.approx(30.0, rel=0.005)


def bench_table(path: Path = CHIRP) -> dict[str, Any]:
    return tomllib.loads(path.read_text(encoding="utf-8"))


def write(tmp_path: Path, data: dict[str, Any], name: str = "p.toml") -> Path:
    import sys

    sys.path.insert(0, str(ROOT / "tests" / "rig"))
    from rig_harness import dump_toml

    path = tmp_path / name
    path.write_text(dump_toml(data), encoding="utf-8")
    return path


def test_shipped_bench_protocols_load_with_the_wearer_standing() -> None:
    for path, kind in ((CHIRP, "chirp"), (STEPS, "steps")):
        proto = load_protocol(path)
        assert proto.body.controller.reference.kind == kind
        assert all(s.motion.kind == "stand" for s in proto.subjects)
    assert load_protocol(ROOT / "protocols" / "stoop-8s.toml").body.controller.reference.kind == "impedance"


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (
            {"bias_n": 200.0, "amplitude_n": 60.0},
            "controller.reference.amplitude_n: bias_n + amplitude_n = 260 N exceeds safety.force_ref_limit_n",
        ),
        (
            {"bias_n": 30.0, "amplitude_n": 40.0},
            "controller.reference.amplitude_n: bias_n - amplitude_n = -10 N is below the cable-slack guard",
        ),
        ({"bias_n": 46.0, "amplitude_n": 40.0}, "below the cable-slack guard of 8 N"),  # the minimum tension
        ({"f_start_hz": 40.0, "f_stop_hz": 30.0}, "controller.reference.f_stop_hz must be above"),
        ({"f_stop_hz": 300.0}, "controller.reference.f_stop_hz must be at most 200"),
        ({"kind": "square"}, "controller.reference.kind must be one of"),
        ({"bias_n": "high"}, "controller.reference.bias_n must be a number"),
    ],
)
def test_bad_reference_is_refused_on_load(tmp_path: Path, change: dict[str, Any], words: str) -> None:
    data = bench_table()
    data["controller"]["reference"].update(change)
    path = write(tmp_path, data)
    with pytest.raises(ConfigError) as err:
        load_protocol(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: ") and words in msg and "\n" not in msg
    # the CLI: one sentence on stderr, exit status 2, no traceback
    res = CliRunner().invoke(app, ["run-trial", str(path), "-o", str(tmp_path / "out"), "-q"])
    assert res.exit_code == 2 and words in res.output and "Traceback" not in res.output
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_a_lower_force_limit_refuses_the_reference(tmp_path: Path) -> None:
    data = bench_table()
    data["safety"]["force_ref_limit_n"] = 100.0
    with pytest.raises(ConfigError, match=r"exceeds safety\.force_ref_limit_n = 100 N"):
        load_protocol(write(tmp_path, data))


def test_ramp_outside_the_lead_in_is_refused(tmp_path: Path) -> None:
    data = bench_table()
    data["timing"].update(lead_in_s=1.2, tare_s=0.5, ramp_s=1.0)
    with pytest.raises(ConfigError, match=r"timing\.ramp_s: a bench reference needs the tare and the ramp"):
        load_protocol(write(tmp_path, data))


def test_a_stooping_subject_is_refused_on_a_bench_protocol(tmp_path: Path) -> None:
    data = bench_table()
    data["subjects"][0]["motion"] = {"kind": "stoop"}
    with pytest.raises(ConfigError, match=r"subjects\[0\].motion.kind must be \"stand\""):
        load_protocol(write(tmp_path, data))


def test_the_controller_follows_the_prescribed_reference_through_the_unchanged_pid() -> None:
    cfg = ControllerConfig(reference=ReferenceConfig(kind="steps", bias_n=80.0, amplitude_n=40.0))
    ctl = Controller([cfg], [SafetyConfig()], 1000.0)
    s, cmd = new_sensors(1), new_commands(1)
    with pytest.raises(RuntimeError, match="protocol clock"):
        ctl.step(s, 1.0, cmd, 3.0)
    ctl.use_timing(TIMING)
    s[0, S_FORCE] = 100.0
    ctl.step(s, 1.0, cmd, 3.0)  # phase 0 of cycle 0: 120 N
    assert ctl.force_ref[0] == 120.0
    assert cmd[0, C_MODE] == 1.0
    # the same PID as any trial: kp * error + ki * error * dt on the first tick
    pid = cfg.pid
    assert cmd[0, C_VELOCITY_REF] == pytest.approx(pid.kp_rad_s_per_n * 20.0 + pid.ki_rad_s2_per_n * 20.0 * 1e-3)
    ctl.step(s, 0.5, cmd, 1.0)  # the loop's ramp-in still scales it: lead-in level 40 N x 0.5
    assert ctl.force_ref[0] == 20.0


def test_the_force_limit_clamp_still_applies_at_run_time() -> None:
    """A rig file may lower the limit below what the protocol was checked against: the clamp
    of the kernel bounds the prescribed reference as it bounds the impedance's."""
    cfg = ControllerConfig(reference=ReferenceConfig(kind="steps", bias_n=80.0, amplitude_n=40.0))
    ctl = Controller([cfg], [SafetyConfig(force_ref_limit_n=100.0)], 1000.0, TIMING)
    ctl.step(new_sensors(1), 1.0, new_commands(1), 3.0)
    assert ctl.force_ref[0] == 100.0


@pytest.mark.parametrize(
    ("kind", "value", "words", "latest_s"),
    [
        ("force-spike", 1000.0, "above the hard limit", 0.001),
        # at 40-120 N the load cell's 30 Hz filter keeps the falling force under the rate limit
        # (80 N x 2 pi 30 Hz = 15 kN/s): the take-up check stops it, after 50 mm of cable
        ("cable-break", 0.0, "broken or unhooked cable", 0.5),
    ],
)
def test_a_bench_trial_on_the_sim_is_stopped_by_the_supervisor(
    tmp_path: Path, kind: str, value: float, words: str, latest_s: float
) -> None:
    """The same safety supervisor as any trial: a fault during the chirp stops it, mode 0 from
    the stop on for the hold, the file aborted with the reason."""
    from exo_cli.plant.sim.faults import SimFault
    from exo_cli.run.session import SessionOptions, run_session
    from exo_cli.trial.reader import load_trial

    data = bench_table()
    data["timing"].update(flexion_s=2.0, extension_s=2.0)
    data["controller"]["reference"].update(f_start_hz=0.5)
    proto = load_protocol(write(tmp_path, data))
    fault = SimFault(kind=kind, at_s=4.0, value=value)
    res = run_session(proto, [proto.subject("S1")], SessionOptions(out=tmp_path / "out", faults=[fault]))
    out = res.outcomes[0]
    assert out.status == "aborted" and words in out.reason, out.reason
    trial = load_trial(out.path)
    sig = trial.signals
    stop_t = next(e for e in trial.events if e.kind != "tare").time_s
    assert 4.0 <= stop_t <= 4.0 + latest_s + 1e-9, stop_t
    after = sig["time"] >= stop_t - 1e-9
    assert np.all(sig["drive_mode"][after] == 0) and sig["time"][after][-1] - stop_t >= 0.1 - 1e-9
    # before the fault the prescribed reference was tracked inside its band
    before = (sig["time"] > 2.6) & (sig["time"] < 4.0)
    assert sig["force_ref"][before].min() >= 40.0 - 1e-6 and sig["force_ref"][before].max() <= 120.0 + 1e-6


def test_standing_wearer_does_not_move_on_the_sim(tmp_path: Path) -> None:
    from exo_cli.run.session import SessionOptions, run_session
    from exo_cli.trial.reader import load_trial

    data = bench_table(STEPS)
    data["timing"].update(cycles=1)
    proto = load_protocol(write(tmp_path, data))
    res = run_session(proto, [proto.subject("S1")], SessionOptions(out=tmp_path / "out"))
    trial = load_trial(res.outcomes[0].path, truth=True)
    assert trial.status == "complete"
    assert trial.truth is not None and np.all(trial.truth["trunk_angle"] == 0.0)
    sig = trial.signals
    # cycle and phase mark the excitation: phase 0 high, phase 1 low, -1 outside
    assert np.all(sig["force_ref"][sig["phase"] == 0] == 120.0)
    assert np.all(sig["force_ref"][sig["phase"] == 1] == 40.0)
    assert set(np.unique(sig["cycle"])) == {-1, 0}


def test_replace_keeps_the_standing_motion() -> None:
    proto = load_protocol(CHIRP)
    body = replace(proto.body, timing=replace(proto.body.timing, cycles=2))
    assert all(s.motion.kind == "stand" for s in body.subjects)
