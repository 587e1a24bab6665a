"""The EMG pipeline against scipy called directly, and against a known amplitude modulation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from exo_cli.emg import process as P
from exo_cli.errors import ConfigError


@pytest.mark.parametrize("fs", [2000.0, 800.0])
def test_envelope_is_emg_md_with_scipy(fs: float) -> None:
    rng = np.random.default_rng(1)
    raw = rng.normal(0.0, 1e-4, (int(5 * fs), 3)) + 3e-3  # a DC offset step 1 removes
    x = raw - raw.mean(axis=0)
    bp = signal.butter(4, [30, min(450, 0.45 * fs)], "bandpass", fs=fs, output="sos")
    x = np.abs(signal.sosfiltfilt(bp, x, axis=0))
    lp = signal.butter(4, 6, "lowpass", fs=fs, output="sos")
    expected = signal.sosfiltfilt(lp, x, axis=0)
    got = P.envelope(raw, fs)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(P.envelope(raw[:, 1], fs), expected[:, 1], rtol=0, atol=1e-15)


def _power_fraction(gen: np.ndarray, fs: float) -> float:
    """Power of the generator's noise that the pipeline's zero-phase band-pass keeps:
    int |H_gen|^2 |H_bp|^4 df / int |H_gen|^2 df (filtfilt applies |H_bp|^2 twice)."""
    f, hg = signal.sosfreqz(gen, worN=1 << 16, fs=fs)
    _, hb = signal.sosfreqz(P.bandpass_sos(fs), worN=f, fs=fs)
    pg = np.abs(hg) ** 2
    return float(np.trapezoid(pg * np.abs(hb) ** 4, f) / np.trapezoid(pg, f))


def test_known_modulation_recovered_within_5_pct() -> None:
    """Band-limited Gaussian noise (20-450 Hz, unit variance) times a slow envelope m(t): the
    pipeline's envelope is m(t) x E|w_bp| = m(t) sqrt(2/pi) sqrt(power fraction kept by the
    30-450 Hz band-pass), since the rectified band-passed noise has mean sqrt(2/pi) sigma
    (Gaussian) and the 6 Hz low-pass has unit gain at the modulation's 0.5 Hz."""
    fs, f_mod, cycles = 2000.0, 0.5, 12
    n = int(cycles / f_mod * fs)
    rng = np.random.default_rng(7)
    gen = signal.butter(4, [20, 450], "bandpass", fs=fs, output="sos")
    w = signal.sosfilt(gen, rng.standard_normal(n + 4000))[4000:]
    w /= w.std()
    t = np.arange(n) / fs
    m = 1.0 + 0.6 * np.sin(2 * np.pi * f_mod * t) ** 2 + 0.3 * np.sin(2 * np.pi * 2 * f_mod * t)
    gain = np.sqrt(2 / np.pi) * np.sqrt(_power_fraction(gen, fs))
    env = P.envelope(2e-4 * m * w, fs) / 2e-4
    per = int(fs / f_mod)
    mean_env = env[: cycles * per].reshape(cycles, per).mean(axis=0)
    truth = gain * m[:per]
    rms_err = np.sqrt(np.mean((mean_env - truth) ** 2)) / np.sqrt(np.mean(truth**2))
    assert rms_err < 0.05, rms_err
    # and a wrong gain (white-noise assumption: no band loss) would fail the same check
    wrong = np.sqrt(2 / np.pi) * m[:per]
    assert np.sqrt(np.mean((mean_env - wrong) ** 2)) / np.sqrt(np.mean(wrong**2)) > 0.05


def test_mvc_reference_is_best_half_second_over_all_efforts() -> None:
    fs = 1000.0
    a = np.zeros((3000, 2))
    a[1000:1600, 0] = 2.0  # 0.6 s at 2 -> best 0.5 s mean 2
    b = np.zeros((3000, 2))
    b[500:800, 0] = 3.0  # 0.3 s at 3 -> best 0.5 s mean 1.8
    b[:, 1] = 1.0
    ref = P.mvc_reference([a, b], fs)
    np.testing.assert_allclose(ref, [2.0, 1.0])
    np.testing.assert_allclose(P.percent_mvc(np.array([[1.0, 0.5]]), ref), [[50.0, 50.0]])
    with pytest.raises(ConfigError):
        P.percent_mvc(np.ones((2, 2)), np.array([1.0, 0.0]))


def test_too_slow_or_short_is_one_sentence() -> None:
    with pytest.raises(ConfigError, match="too slow"):
        P.envelope(np.zeros(100), 60.0)
    with pytest.raises(ConfigError, match="at least"):
        P.envelope(np.zeros(10), 2000.0)
