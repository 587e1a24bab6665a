"""The force loop in python-control: it agrees with the hand-written rule, its Pade delays agree
with the exact ones, and the plant's loop predicts the simulated plant."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from exo_cli.control import loop_model as lm
from exo_cli.control.tuning import PidDesignInputs, design_pid
from exo_cli.plant.sim.params import SimParams
from exo_cli.protocol.schema import PidConfig

DESIGNS = [
    PidDesignInputs(),
    PidDesignInputs(delay_s=0.0005),
    PidDesignInputs(delay_s=0.006, load_cell_filter_hz=50.0),
    PidDesignInputs(interface_stiffness_n_per_m=7500.0, velocity_bandwidth_hz=50.0, integral_ratio=0.1),
    PidDesignInputs(phase_margin_deg=45.0, rate_hz=500.0),
    PidDesignInputs(min_gain_margin_db=24.0),  # the gain-margin floor binds (60 deg leave 18.4 dB)
]


@pytest.mark.parametrize("d", DESIGNS)
def test_python_control_agrees_with_the_hand_written_rule(d: PidDesignInputs) -> None:
    """Crossover to 1e-6 (relative), phase margin to 1e-4 deg, gain margin to 1e-4 dB."""
    r = design_pid(d)
    m = lm.loop_from_design_inputs(d, r.kp_rad_s_per_n, r.ki_rad_s2_per_n)
    assert m.crossover_rad_s == pytest.approx(r.crossover_rad_s, rel=1e-6)
    assert m.phase_margin_deg == pytest.approx(r.phase_margin_deg, abs=1e-4)
    assert m.gain_margin_db == pytest.approx(r.gain_margin_db, abs=1e-4)
    assert m.series_stiffness_n_per_m == pytest.approx(r.series_stiffness_n_per_m)


def test_margins_move_with_the_gain() -> None:
    """Doubling kp (ki with it) raises the crossover and costs 6.02 dB of gain margin."""
    d = PidDesignInputs()
    r = design_pid(d)
    a = lm.loop_from_design_inputs(d, r.kp_rad_s_per_n, r.ki_rad_s2_per_n)
    b = lm.loop_from_design_inputs(d, 2 * r.kp_rad_s_per_n, 2 * r.ki_rad_s2_per_n)
    assert b.crossover_rad_s > 1.5 * a.crossover_rad_s
    assert b.phase_margin_deg < a.phase_margin_deg
    assert a.gain_margin_db - b.gain_margin_db == pytest.approx(20 * math.log10(2), abs=1e-3)


def _plant_loop(scale: float = 1.0, force_n: float = 200.0) -> lm.LoopModel:
    p = SimParams()
    p = replace(p, interface=replace(p.interface, stiffness_scale=scale))
    r = design_pid()
    pid = PidConfig(kp_rad_s_per_n=r.kp_rad_s_per_n, ki_rad_s2_per_n=r.ki_rad_s2_per_n)
    return lm.loop_from_plant(p, pid, 1000.0, force_n)


@pytest.mark.parametrize("which", ["plant", "design"])
def test_pade_loop_agrees_with_the_exact_delays(which: str) -> None:
    """The state-space objects (Pade delays) against the exact frequency response: within
    0.1 % in magnitude and 0.1 deg in phase up to 200 Hz (ten times the loop's bandwidth),
    closed loop too; and the margins python-control finds on the Pade loop are the same."""
    import control

    m = _plant_loop() if which == "plant" else lm.loop_from_design_inputs(PidDesignInputs(), 1.1, 7.4)
    w = np.logspace(-1, math.log10(2 * math.pi * 200), 300)
    exact = lm.open_loop_response(m, w)
    pade = np.asarray(m.open_loop(1j * w)).ravel()
    assert np.max(np.abs(np.abs(pade / exact) - 1)) < 1e-3
    assert np.max(np.abs(np.degrees(np.angle(pade / exact)))) < 0.1
    f = w / (2 * math.pi)
    for sig, sys in (("measured", m.closed_loop), ("true", m.closed_loop_true)):
        ex = lm.frequency_response(m, f, signal=sig)
        pa = np.asarray(sys(1j * w)).ravel()
        assert np.max(np.abs(pa - ex) / np.abs(ex)) < 1e-3
    frd = control.frd(np.asarray(m.open_loop(1j * lm.MARGIN_GRID_RAD_S)).ravel(), lm.MARGIN_GRID_RAD_S)
    gm, pm, _, _, wgc, _ = control.stability_margins(frd)
    assert wgc == pytest.approx(m.crossover_rad_s, rel=1e-4)
    assert pm == pytest.approx(m.phase_margin_deg, abs=0.05)
    assert 20 * math.log10(gm) == pytest.approx(m.gain_margin_db, abs=0.05)


@pytest.mark.parametrize("scale", [1e-7, 1e-4, 0.3, 1.0, 3.0, 30.0])
@pytest.mark.parametrize("force_n", [20.0, 200.0])
def test_vectorised_margins_are_python_controls(scale: float, force_n: float) -> None:
    """lm._margins is control.stability_margins' algorithm with the spline evaluated for all
    frequencies at once: the same crossover, margins and phase crossover, bit for bit, from a
    loop that never reaches |L| = 1 (scale 1e-7: no crossover, an infinite phase margin) to an
    unstable one (scale 30)."""
    import control

    w = lm.MARGIN_GRID_RAD_S
    r = scale * lm.open_loop_response(_plant_loop(force_n=force_n), w)
    gm, pm, _, wpc, wgc, _ = control.stability_margins(control.frd(r, w))
    gm_db = 20 * math.log10(gm) if np.isfinite(gm) and gm > 0 else math.inf
    ours = lm._margins(r, w)
    np.testing.assert_array_equal(np.array(ours), np.array([wgc, pm, gm_db, wpc], dtype=float))


def test_step_response_settles_on_the_reference() -> None:
    """Unit step: starts at 0, ends at 1 (integral action), the true force ahead of the
    measured one (the load cell's filter and return delay)."""
    m = _plant_loop()
    t = np.arange(0.0, 1.5, 0.001)
    y = lm.step_response(m, t)
    yt = lm.step_response(m, t, signal="true")
    assert abs(y[0]) < 1e-6 and y[-1] == pytest.approx(1.0, abs=2e-3)
    assert yt[-1] == pytest.approx(1.0, abs=2e-3)
    i = int(np.argmax(y > 0.5))
    assert yt[i] > y[i]
    # the step's final value agrees with the frequency response's DC gain
    assert abs(lm.frequency_response(m, 1e-4)[0]) == pytest.approx(1.0, abs=1e-3)


def test_plant_stiffness_at_the_operating_point() -> None:
    """Cable in series with scale (k_low + a F): softer at low force and for a softer wearer;
    the loop is slower there (the same gains)."""
    p = SimParams()
    ki = lm.interface_tangent_stiffness(p, 200.0)
    assert ki == pytest.approx(3000.0 + 60.0 * 200.0)
    nominal = _plant_loop()
    assert nominal.series_stiffness_n_per_m == pytest.approx(1 / (1 / 40_000 + 1 / ki))
    soft = _plant_loop(scale=0.5)
    low = _plant_loop(force_n=20.0)
    assert soft.series_stiffness_n_per_m < nominal.series_stiffness_n_per_m
    assert soft.crossover_rad_s < nominal.crossover_rad_s
    assert low.crossover_rad_s < nominal.crossover_rad_s


def test_forward_plant_is_the_integrator_through_the_series_stiffness() -> None:
    """Below the velocity loop and the interface's damper, P(jw) = k_s (r_p / N) / (jw); far
    above the damper's corner the cable alone sets the stiffness."""
    p = SimParams()
    forward, ks = lm.plant_forward(p, 200.0)
    w = 0.5
    gain = abs(complex(forward(1j * w))) * w
    # within 1 %: the velocity loop works against the spring of the cable (its integral's loop
    # gain is finite at low frequency, about 100)
    assert gain == pytest.approx(ks * 0.05 / 36, rel=1e-2)
    # with a negligible damper the stiffness stays the series one at 300 rad/s
    stiff = replace(p, interface=replace(p.interface, damping_n_s_per_m=1.0))
    fw2, _ = lm.plant_forward(stiff, 200.0)
    w = 300.0
    vel = abs(complex(fw2(1j * w))) * w / (0.05 / 36)
    both = abs(complex(forward(1j * w))) * w / (0.05 / 36)
    assert vel < 1.1 * ks  # velocity loop still near 1 at 48 Hz (its bandwidth is 100 Hz)
    assert both > 1.5 * ks  # the damper stiffens the interface towards the cable's 40 N/mm


def test_per_tick_filter_leads_the_continuous_one_by_half_a_tick() -> None:
    """The drive's filter y_k = y_(k-1) + alpha (x_k - y_(k-1)) with alpha = 1 - exp(-w T)
    (exo_cli.plant.sim.kernel) against 1 / (1 + s / w) exp(+s T / 2), which loop_from_plant
    uses: within 0.3 deg and 0.5 % up to 50 Hz (without the lead: 8.7 deg off at 50 Hz)."""
    T, w_lp = 1e-3, 2 * math.pi * 30.0
    alpha = 1 - math.exp(-w_lp * T)
    w = 2 * math.pi * np.linspace(0.1, 50.0, 200)
    z = np.exp(1j * w * T)
    discrete = alpha * z / (z - (1 - alpha))
    model = 1 / (1 + 1j * w / w_lp) * np.exp(1j * w * T / 2)
    assert np.max(np.abs(np.abs(discrete / model) - 1)) < 5e-3
    assert np.max(np.abs(np.degrees(np.angle(discrete / model)))) < 0.3
    lagging = 1 / (1 + 1j * w / w_lp)
    assert np.max(np.abs(np.degrees(np.angle(discrete / lagging)))) > 8.0


def _simulate_multisine(params: SimParams, pid: PidConfig, freqs_hz: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """The simulated plant (standing still, a 60 s lead-in) under a PI written as
    exo_cli.control.kernel's (u = kp e + I, then I += ki e dt), the reference 80 N plus a
    multisine of 8 N per line; the measured/reference ratio at ``freqs_hz`` over 3-8 s."""
    from exo_cli.plant import base as B
    from exo_cli.plant.sim.plant import SimElement, SimPlant
    from exo_cli.protocol.schema import MotionConfig, TimingConfig

    rate, dur = 1000.0, 8.0
    plant = SimPlant([SimElement(params, MotionConfig(), 0, 0)], TimingConfig(lead_in_s=60.0, cycles=1))
    n = int(dur * rate)
    t = np.arange(n) / rate
    ref = 80.0 * np.clip(t, 0, 1) + (t > 2.0) * 8.0 * sum(
        np.sin(2 * math.pi * f * t + 1.3 * i * i) for i, f in enumerate(freqs_hz)
    )
    meas = np.zeros(n)
    sens = np.zeros((1, B.N_SENSORS))
    cmd = np.zeros((1, B.N_COMMANDS))
    integral = 0.0
    for k in range(n):
        plant.read(sens)
        e = ref[k] - sens[0, B.S_FORCE]
        cmd[0, B.C_MODE] = 1.0
        cmd[0, B.C_VELOCITY_REF] = pid.kp_rad_s_per_n * e + integral
        integral += pid.ki_rad_s2_per_n * e / rate
        plant.command(cmd)
        plant.advance()
        meas[k] = sens[0, B.S_FORCE]
    sel = t >= 3.0  # 5 s: lines every 0.2 Hz
    fr = np.fft.rfftfreq(int(sel.sum()), 1 / rate)
    idx = [int(np.argmin(np.abs(fr - f))) for f in freqs_hz]
    return np.fft.rfft(meas[sel])[idx] / np.fft.rfft(ref[sel])[idx], fr[idx]


@pytest.mark.parametrize("gain", [1.0, 2.5])
def test_plant_loop_predicts_the_simulated_plant(gain: float) -> None:
    """loop_from_plant against the simulated plant itself, measured with a multisine around
    80 N: within 0.5 dB and 3 deg from 1 to 15 Hz. The sheath's capstan friction is off here
    (mu = 0): it is what the linear model leaves out (with mu = 0.1 the simulated loop is up to
    1.6 dB lower above 4 Hz), as are the load cell's noise and drift."""
    p = SimParams()
    p = replace(p, cable=replace(p.cable, mu=0.0), load_cell=replace(p.load_cell, noise_rms_n=0.0, drift_n=0.0))
    r = design_pid()
    pid = PidConfig(kp_rad_s_per_n=gain * r.kp_rad_s_per_n, ki_rad_s2_per_n=gain * r.ki_rad_s2_per_n)
    freqs = [1.0, 2.0, 4.0, 7.0, 10.0, 15.0]
    measured, at = _simulate_multisine(p, pid, freqs)
    assert np.allclose(at, freqs)
    predicted = lm.frequency_response(lm.loop_from_plant(p, pid, 1000.0, 80.0), at)
    db = 20 * np.log10(np.abs(measured / predicted))
    deg = np.degrees(np.angle(measured / predicted))
    assert np.max(np.abs(db)) < 0.5, db
    assert np.max(np.abs(deg)) < 3.0, deg
