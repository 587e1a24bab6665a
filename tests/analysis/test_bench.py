"""Bench metrics (exo_cli.analysis.bench) against closed forms: a first-order system's -3 dB point
and phase there, a second-order system's resonance peak, a second-order step's rise time,
overshoot and settling time; the step finder and the coherence rule; the JSON and the table."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal
from scipy.optimize import brentq

from exo_cli.analysis.bench import (
    MIN_SEGMENTS,
    Step,
    bandwidth_metrics,
    find_steps,
    frequency_response,
    pooled_steps,
    segment_length,
    step_metrics,
    welch_spectra,
)

RATE = 1000.0


def excite(n: int, seed: int = 0) -> np.ndarray:
    """Broadband excitation: white noise (every frequency excited in every segment)."""
    return np.random.default_rng(seed).standard_normal(n)


def through(system: tuple[np.ndarray, np.ndarray], r: np.ndarray) -> np.ndarray:
    """r through a continuous system, discretised bilinearly with the -3 dB point prewarped."""
    b, a = system
    bd, ad = signal.bilinear(b, a, fs=RATE)
    return signal.lfilter(bd, ad, r)


def test_first_order_minus_3db_point_and_phase() -> None:
    fc = 4.0
    wc = 2 * math.pi * fc
    r = excite(200_000)
    f = through((np.array([wc]), np.array([1.0, wc])), r)
    fr = frequency_response(r, f, RATE)
    assert fr.segments >= MIN_SEGMENTS
    m = bandwidth_metrics(fr)
    # |H| = 1 / sqrt(1 + (f/fc)^2): 3.01 dB down at fc (the 3 dB point is 0.2 % above it)
    f3 = fc * math.sqrt(10**0.3 - 1)
    assert m["bandwidth_hz"] == pytest.approx(f3, rel=0.02)
    assert m["phase_at_bandwidth_deg"] == pytest.approx(-math.degrees(math.atan(f3 / fc)), abs=1.5)
    assert m["peak_db"] == pytest.approx(0.0, abs=0.05)  # no resonance
    assert m["low_level_db"] == pytest.approx(0.0, abs=0.2)


def test_second_order_resonance_peak() -> None:
    fn, zeta = 5.0, 0.2
    wn = 2 * math.pi * fn
    r = excite(400_000, seed=1)
    f = through((np.array([wn**2]), np.array([1.0, 2 * zeta * wn, wn**2])), r)
    m = bandwidth_metrics(frequency_response(r, f, RATE))
    # closed forms: M_r = 1 / (2 zeta sqrt(1 - zeta^2)) at fn sqrt(1 - 2 zeta^2); the -3 dB point
    mr_db = 20 * math.log10(1 / (2 * zeta * math.sqrt(1 - zeta**2)))
    x = 1 - 2 * zeta**2
    f3 = fn * math.sqrt(x + math.sqrt(x**2 + 1))
    assert m["peak_db"] == pytest.approx(mr_db, abs=0.35)  # the bin width (0.02 Hz) flattens the peak a little
    assert m["peak_hz"] == pytest.approx(fn * math.sqrt(1 - 2 * zeta**2), abs=0.1)
    assert m["bandwidth_hz"] == pytest.approx(f3, rel=0.02)


def test_low_coherence_frequencies_do_not_count() -> None:
    """Noise on the force where the reference has no energy: those frequencies drop out."""
    rng = np.random.default_rng(2)
    r = signal.lfilter(*signal.butter(4, 10.0, fs=RATE), rng.standard_normal(200_000))  # nothing above ~20 Hz
    f = r + 0.05 * rng.standard_normal(r.size)
    fr = frequency_response(r, f, RATE)
    assert np.all(fr.coherence[fr.counted] >= 0.8)
    assert fr.counted[(fr.freq_hz > 1) & (fr.freq_hz < 8)].all()
    assert not fr.counted[fr.freq_hz > 40].any()
    assert not fr.counted[fr.freq_hz == 0].any()
    # a band limits what counts
    banded = frequency_response(r, f, RATE, band_hz=(2.0, 5.0))
    assert banded.freq_hz[banded.counted].min() >= 2.0 and banded.freq_hz[banded.counted].max() <= 5.0
    m = bandwidth_metrics(banded)
    assert m["bandwidth_hz"] is None  # |H| = 1 wherever it counts: no -3 dB point
    assert m["peak_db"] < 0.6  # the largest of ~130 bins of Welch scatter (about 0.1 dB each at this SNR)


def test_welch_uses_at_least_eight_half_overlapping_segments() -> None:
    n = 9000
    assert segment_length(n) == 2000  # 9 half-segments of 1000
    s = welch_spectra(np.zeros(n) + excite(n), excite(n, 3), RATE)
    assert s.segments == MIN_SEGMENTS and s.nperseg == 2000
    with pytest.raises(ValueError, match="fewer than 8"):
        welch_spectra(excite(5000), excite(5000), RATE, nperseg=2000)


def second_order_step(t: np.ndarray, wn: float, zeta: float) -> np.ndarray:
    wd = wn * math.sqrt(1 - zeta**2)
    return 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))


@pytest.mark.parametrize(("size", "zeta"), [(80.0, 0.3), (-80.0, 0.3), (50.0, 0.6)])
def test_second_order_step_closed_form(size: float, zeta: float) -> None:
    wn = 2 * math.pi * 3.0
    rate = 10_000.0  # fine sampling: the metrics interpolate between samples
    before, n_hold = 40.0 if size > 0 else 120.0, 40_000
    t = np.arange(n_hold) / rate
    y = second_order_step(t, wn, zeta)
    force = np.concatenate([np.full(100, before), before + size * y])
    ref = np.concatenate([np.full(100, before), np.full(n_hold, before + size)])
    (st,) = find_steps(ref)
    assert (st.start, st.before_n, st.after_n) == (100, before, before + size)
    m = step_metrics(force, st, rate)
    # closed forms: overshoot exp(-zeta pi / sqrt(1 - zeta^2)); rise and settling from the exact
    # response y(t) (root-found), the settling time inside the envelope bound
    assert m["overshoot_pct"] == pytest.approx(100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), rel=1e-3)

    def y_at(tt: float) -> float:
        return float(second_order_step(np.array([tt]), wn, zeta)[0])

    t_peak = math.pi / (wn * math.sqrt(1 - zeta**2))
    t10 = brentq(lambda tt: y_at(tt) - 0.1, 0.0, t_peak)
    t90 = brentq(lambda tt: y_at(tt) - 0.9, 0.0, t_peak)
    assert m["rise_time_s"] == pytest.approx(t90 - t10, abs=2 / rate)
    # settling: the last time |y - 1| = 0.02 (scan the exact response, then refine)
    fine = np.arange(0, 4.0, 1e-4)
    out = np.flatnonzero(np.abs(second_order_step(fine, wn, zeta) - 1) > 0.02)
    j = int(out[-1])
    ts = brentq(lambda tt: abs(y_at(tt) - 1) - 0.02, fine[j], fine[j + 1])
    assert m["settling_time_s"] == pytest.approx(ts, abs=2 / rate)
    assert ts <= -math.log(0.02 * math.sqrt(1 - zeta**2)) / (zeta * wn)  # the envelope bound
    assert m["steady_state_error_n"] == pytest.approx(0.0, abs=1e-6)
    assert m["size_n"] == size


def test_steady_state_error_and_a_step_that_never_settles() -> None:
    rate = 1000.0
    ref = np.concatenate([np.full(50, 40.0), np.full(1000, 120.0)])
    force = np.concatenate([np.full(50, 40.0), np.full(1000, 117.0)])  # 3 N short, at once
    (st,) = find_steps(ref)
    m = step_metrics(force, st, rate)
    assert m["steady_state_error_n"] == pytest.approx(-3.0)
    assert m["settling_time_s"] is None  # 3.75 % of the step off: never within 2 %
    assert m["overshoot_pct"] == 0.0
    assert m["rise_time_s"] == pytest.approx(0.0)


def test_find_steps_ignores_ramps_and_keeps_inside() -> None:
    ramp = np.linspace(0.0, 40.0, 1000)  # 0.04 N per sample: a ramp, not a step
    ref = np.concatenate([ramp, np.full(500, 40.0), np.full(2000, 120.0), np.full(2000, 40.0), np.linspace(40, 0, 500)])
    inside = np.zeros(ref.size, dtype=bool)
    inside[1500:5500] = True
    steps = find_steps(ref, inside)
    assert steps == [Step(1500, 3500, 40.0, 120.0), Step(3500, 5500, 120.0, 40.0)]
    assert find_steps(np.full(100, 80.0)) == []


def test_pooled_steps_mean_and_sd() -> None:
    steps = [
        {"rise_time_s": 0.1, "overshoot_pct": 10.0, "settling_time_s": 0.5, "steady_state_error_n": 0.0},
        {"rise_time_s": 0.2, "overshoot_pct": 20.0, "settling_time_s": None, "steady_state_error_n": 1.0},
        {"rise_time_s": 0.3, "overshoot_pct": 30.0, "settling_time_s": 0.7, "steady_state_error_n": 2.0},
    ]
    p = pooled_steps(steps)
    assert p["count"] == 3
    assert p["rise_time_s_mean"] == pytest.approx(0.2) and p["rise_time_s_sd"] == pytest.approx(0.1)
    assert p["overshoot_pct_sd"] == pytest.approx(10.0)
    assert p["settling_time_s_mean"] == pytest.approx(0.6) and p["settling_time_s_missing"] == 1
    assert pooled_steps([])["rise_time_s_mean"] is None
