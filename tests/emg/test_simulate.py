"""The simulated subject's EMG (design/emg.md "Simulated EMG")."""

from __future__ import annotations

import numpy as np

from exo_cli.emg import process as P
from exo_cli.emg import quality as Q
from exo_cli.emg import simulate as S
from exo_cli.models.params import BodyParams

LABELS = ("A", "B", "C")


def test_constants_depend_on_subject_and_seed_only() -> None:
    a = S.draw_constants("S1", 0, LABELS)
    assert a == S.draw_constants("S1", 0, LABELS)
    assert a != S.draw_constants("S1", 1, LABELS) and a != S.draw_constants("S2", 0, LABELS)
    # a channel keeps its constants whatever the montage's order
    b = S.draw_constants("S1", 0, ("C", "A"))
    assert b.gain_v == (a.gain_v[2], a.gain_v[0]) and b.mvc_moment_nm == a.mvc_moment_nm
    for key, (lo, hi) in S.RANGES.items():
        values = getattr(a, key)
        for v in values if isinstance(values, tuple) else (values,):
            assert lo <= v <= hi, key


def _stoop(n: int = 16000, fs: float = 2000.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) / fs
    theta = 1.8 * 0.5 * (1 - np.cos(2 * np.pi * t / t[-1]))  # up to 1.8 rad and back
    return t, theta


def test_activation_follows_eq9_with_relaxation_and_concentric_factor() -> None:
    t, theta = _stoop()
    body = BodyParams.for_subject(72, 1.72, load_mass_kg=15)
    c = S.draw_constants("S1", 0, LABELS)
    # without relaxation and concentric factor: F_e / F_e,mvc exactly
    plain = S.SubjectEmg(**{**c.__dict__, "fr_level": 1.0, "concentric_c": 0.0})
    a_plain, f_e = S.stoop_activation(t, theta, np.zeros_like(t), body, plain, 1.8)
    np.testing.assert_allclose(a_plain, np.clip(f_e / (c.mvc_moment_nm / body.erector_arm_m), 0, 1.2))
    a0, _ = S.stoop_activation(t, theta, np.zeros_like(t), body, c, 1.8)
    a1, _ = S.stoop_activation(t, theta, np.full_like(t, 150.0), body, c, 1.8)
    assert np.all(a1 <= a0 + 1e-12) and a1.mean() < 0.9 * a0.mean()  # assistance lowers it
    bottom = np.argmax(theta)
    assert a0[bottom] < (c.fr_level + 0.02) * a_plain[bottom]  # relaxed at full flexion
    # extension (second half) at the same angle as flexion: higher (concentric factor)
    i = len(t) // 4
    j = len(t) - 1 - i
    np.testing.assert_allclose(theta[i], theta[j], rtol=1e-6)
    assert a0[j] > a0[i] * (1 + 0.5 * c.concentric_c)


def test_mvc_efforts_and_end_to_end_percent_mvc() -> None:
    """The MVC protocol's efforts give the reference; a stoop of the same subject and seed then
    reads 100 x its activation in %MVC through the whole pipeline, up to the noise and one bias:
    the reference is the *highest* 0.5 s moving mean (emg.md), which sits above the plateau's
    mean by the envelope's noise (about 2 SD of a 0.5 s mean of rectified 30-450 Hz noise over
    ~18 windows: +5-8 %), so %MVC reads a few % low, by the same factor at every level."""
    fs = S.FS_HZ
    t = np.arange(int(30 * fs)) / fs
    cycle = np.where(t < 2, -1, ((t - 2) // 10).astype(int))
    phase = np.where(cycle < 0, -1, np.where(((t - 2) % 10) < 5, 0, 1))
    a = S.mvc_activation(t, cycle, phase)
    assert a.max() == 1.0 and np.all(a[phase == 1] == 0) and np.all(a[cycle < 0] == 0)
    c = S.draw_constants("S1", 3, LABELS)
    raw_mvc = S.raw_emg(np.repeat(a[:, None], 3, 1), c, (1, 2))
    env_mvc = P.envelope(raw_mvc, fs)
    ref = P.mvc_reference([env_mvc[(cycle == k) & (phase == 0)] for k in range(3)], fs)
    act = 0.1 + 0.3 * (1 - np.cos(2 * np.pi * t / 5)) / 2  # a slow 0.1-0.4 activation
    raw = S.raw_emg(np.repeat(act[:, None], 3, 1), c, (3, 4))
    pct = P.percent_mvc(P.envelope(raw, fs), ref)
    mid = slice(int(fs), -int(fs))
    low, high = act < 0.25, act >= 0.25
    for ch in range(3):
        ratio = pct[mid, ch].mean() / (100 * act[mid].mean())
        assert 0.88 < ratio < 1.0, ratio
        r_low = pct[mid, ch][low[mid]].mean() / (100 * act[mid][low[mid]].mean())
        r_high = pct[mid, ch][high[mid]].mean() / (100 * act[mid][high[mid]].mean())
        assert abs(r_low - r_high) < 0.03  # one factor at every level: reductions are unbiased


def test_mains_option_raises_the_quality_flag() -> None:
    c = S.draw_constants("S1", 0, LABELS)
    act = np.full((20000, 3), 0.2)
    clean = S.raw_emg(act, c, (5,))
    dirty = S.raw_emg(act, c, (5,), S.SimEmgOptions(mains_hz=50.0, mains_v=200e-6))
    assert np.all(Q.mains_ratio(clean, S.FS_HZ) < Q.MAINS_RATIO)
    assert np.all(Q.mains_ratio(dirty, S.FS_HZ) > Q.MAINS_RATIO)
    ecg = S.raw_emg(act, c, (5,), S.SimEmgOptions(ecg_v=100e-6))
    assert np.abs(ecg - clean).max() > 50e-6


def test_blocks_join_into_one_record() -> None:
    """The band-pass carries its state across blocks: any block size gives the same record."""
    c = S.draw_constants("S1", 0, LABELS)
    act = np.linspace(0, 0.5, 30000)
    opts = S.SimEmgOptions(mains_hz=60.0, ecg_v=50e-6)
    whole = np.concatenate(list(S.raw_blocks(act, c, (9,), opts, block_rows=1 << 17)))
    parts = np.concatenate(list(S.raw_blocks(act, c, (9,), opts, block_rows=7000)))
    assert whole.shape == (30000, 3)
    np.testing.assert_allclose(parts, whole, rtol=0, atol=1e-9)  # float32 volts: last-bit filter rounding
    # the filtered noise has unit variance (the theoretical norm): the raw SD matches g a
    flat = np.concatenate(list(S.raw_blocks(np.full(40000, 0.5), c, (3,))))
    np.testing.assert_allclose(flat.std(axis=0), 0.5 * np.asarray(c.gain_v), rtol=0.04)


def test_the_simulator_filter_is_scipys() -> None:
    from scipy import signal

    np.testing.assert_allclose(
        S.NOISE_SOS, signal.butter(4, list(S.NOISE_BAND_HZ), "bandpass", fs=S.FS_HZ, output="sos"), rtol=1e-13
    )
    x = np.random.default_rng(2).standard_normal((5000, 2))
    zi = np.zeros((4, 2, 2))
    y1 = S.sosfilt(S.NOISE_SOS, x[:3000], zi)
    y2 = S.sosfilt(S.NOISE_SOS, x[3000:], zi)
    ref = signal.sosfilt(S.NOISE_SOS, x, axis=0)
    np.testing.assert_allclose(np.vstack([y1, y2]), ref, rtol=0, atol=1e-12)
