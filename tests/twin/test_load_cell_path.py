"""The load cell's noise and filter follow the force's path: on a rig whose drive is read once
per host tick from its own clock, held-over readings turn the force's motion into broadband
error above 200 Hz, which the in-trial noise fit would take for the load cell's noise."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any, cast

import numpy as np
from scipy.signal import lfilter

from exo_cli.twin import identify, regressions
from exo_cli.twin.replay import Recording

RATE_HZ = 1000.0
TARE = 500
CYCLE = 8000
NOISE_N, LOWPASS_HZ = 0.3, 30.0  # the simulated plant's nominal load cell (design/plant.md)


def _rig_recording(jitter: bool, seed: int = 3) -> Recording:
    """A synthetic rig file: a standing tare (no motion), then two 8 s cycles of a stoop force
    with the 24 tones to 30 Hz of the closed-loop reference; the load cell's white noise through
    its first-order low-pass, on the drive's clock, sent at the DBC's 0.01 N step. With
    ``jitter`` the host reads the latest drive sample at a slipping phase (held and skipped
    readings, the whole reading at once, as the emulator's snapshot); without, every tick fresh."""
    rng = np.random.default_rng(seed)
    n = TARE + 2 * CYCLE + 2
    t = np.arange(n) / RATE_HZ
    alpha = 1.0 - math.exp(-2.0 * math.pi * LOWPASS_HZ / RATE_HZ)
    noise = lfilter([alpha], [1.0, alpha - 1.0], rng.normal(0.0, NOISE_N, n))
    start_s = (TARE + 20) / RATE_HZ  # the drive enables after the tare, the motion a little later
    move = t >= start_s
    tm = t - start_s
    tones = sum(
        (40.0 / math.sqrt(24)) * np.sin(2.0 * math.pi * f * tm + rng.uniform(0, 2 * math.pi))
        for f in np.geomspace(0.1, 30.0, 24)
    )
    ramp = np.clip(tm, 0.0, 1.0)  # the reference ramps in over 1 s: no step in the force
    motion = np.where(move, ramp * (80.0 + tones) + 60.0 * np.sin(math.pi * tm / 8.0) ** 2, 0.0)
    force = np.round((motion + noise) / 0.01) * 0.01
    position = np.cumsum(np.where(move, 0.02 * np.cos(2 * math.pi * tm / 8.0), 0.0)) + rng.normal(0, 1e-6, n)
    velocity = np.gradient(position) * RATE_HZ
    if jitter:
        phase = 0.9 + np.clip(rng.normal(0.0, 0.1, n), -0.4, 0.4)
        j = np.clip(np.floor(np.arange(n) + phase).astype(int), 0, n - 1)
    else:
        j = np.arange(n)
    cycle = np.full(n, -1, dtype=np.int32)
    cycle[TARE : TARE + CYCLE] = 0
    cycle[TARE + CYCLE : TARE + 2 * CYCLE] = 1
    signals = {"force": force[j], "motor_position": position[j], "motor_velocity": velocity[j], "cycle": cycle}
    rec: Any = SimpleNamespace(signals=signals, rate_hz=RATE_HZ, tare_ticks=TARE, attrs={"plant": "rig"})
    return cast(Recording, rec)


def test_held_readings_on_a_rig_do_not_pass_for_the_load_cells_noise() -> None:
    """The nominal load cell (30 Hz, 0.3 N) inside the intervals despite the held readings (the
    in-trial fit put the corner above 500 Hz and the noise at twice the truth here)."""
    hz, hz_lo, hz_hi, noise, n_lo, n_hi = identify.load_cell_noise(_rig_recording(jitter=True), [0, 1])
    assert hz_lo <= LOWPASS_HZ <= hz_hi and n_lo <= NOISE_N <= n_hi, (hz, hz_lo, hz_hi, noise, n_lo, n_hi)


def test_the_force_path_from_the_file() -> None:
    """Held readings are told from the file; a rig's path has no interpolation and the DBC's step."""
    held = _rig_recording(jitter=True)
    assert identify.held_fraction(held, [0, 1]) > 0.05
    path = identify.force_path(held, [0, 1])
    assert not path.in_trial and path.interpolation_b == 0.0 and path.step_n == 0.01
    fresh = _rig_recording(jitter=False)
    assert identify.held_fraction(fresh, [0, 1]) == 0.0
    assert identify.force_path(fresh, [0, 1]).in_trial
    fresh.attrs["plant"] = "sim"
    assert identify.force_path(fresh, [0, 1]).interpolation_b is None  # the simulated transport: fitted


def test_fresh_readings_on_a_rig_use_the_in_trial_spectrum() -> None:
    hz, hz_lo, hz_hi, noise, n_lo, n_hi = identify.load_cell_noise(_rig_recording(jitter=False), [0, 1])
    assert hz_lo <= LOWPASS_HZ <= hz_hi and n_lo <= NOISE_N <= n_hi, (hz, hz_lo, hz_hi, noise, n_lo, n_hi)
    assert n_hi / n_lo < 2.0


def _interpolated(rec: Recording, f: float = 0.5) -> Recording:
    """The same file with its force passed through a transport that interpolates two ticks
    (y = (1 - f) x[k] + f x[k-1], the simulated plant's return path) after the DBC's step: what a
    simulated trial written as a rig recording holds (issue 25)."""
    force = np.asarray(rec.signals["force"], dtype=np.float64)
    out = force.copy()
    out[1:] = (1.0 - f) * force[1:] + f * force[:-1] + 0.001 * f  # off the 0.01 N step
    rec.signals["force"] = out
    return rec


def test_a_rig_file_whose_force_is_off_the_dbc_step_has_its_transport_fitted() -> None:
    """Issue 25's cause: a rig recording whose force had passed through an interpolating
    transport was fitted with no interpolation (a rig's link has none), and Whittle's fit took
    the interpolation's roll-off towards 500 Hz for the filter's: a few Hz, with an interval
    spanning a factor of 10-20. The force off the DBC's step tells that the file is not the
    link's frames as sent: the transport is fitted, and the filter and noise come out right."""
    rec = _interpolated(_rig_recording(jitter=False))
    assert identify.on_step_grid(rec, [0, 1], 0.01) < 0.1
    path = identify.force_path(rec, [0, 1])
    assert path.interpolation_b is None and path.in_trial and "not on the DBC" in path.note
    hz, hz_lo, hz_hi, noise, n_lo, n_hi = identify.load_cell_noise(rec, [0, 1])
    assert hz_lo <= LOWPASS_HZ <= hz_hi and n_lo <= NOISE_N <= n_hi, (hz, hz_lo, hz_hi, noise, n_lo, n_hi)
    assert hz_hi / hz_lo < 2.0 and n_hi / n_lo < 2.0


def test_assuming_no_interpolation_on_such_a_file_was_the_defect(monkeypatch: Any) -> None:
    """The old path (no interpolation, the DBC's step) on the same file: the estimate leaves
    design/plant.md's 20-50 Hz, or its interval spans more than a factor of 2."""
    rec = _interpolated(_rig_recording(jitter=False))
    monkeypatch.setattr(regressions, "force_path", lambda r, c: identify.ForcePath(0.0, 0.01, True))
    hz, hz_lo, hz_hi, *_ = identify.load_cell_noise(rec, [0, 1])
    assert not 20.0 <= hz <= 50.0 or hz_hi / hz_lo > 2.0, (hz, hz_lo, hz_hi)


def test_a_real_links_force_stays_on_the_dbc_step() -> None:
    assert identify.on_step_grid(_rig_recording(jitter=True), [0, 1], 0.01) == 1.0


def _simulated_path(seed: int, noise_n: float, lowpass_hz: float, sensor_delay_s: float) -> Recording:
    """The simulated plant's load-cell path alone (``plant.sim.kernel``): white noise through the
    first-order low-pass, the 16-bit ADC's step (full scale 890 N), the return transport's
    interpolation of two ticks; a 500-tick tare and seven 8 s cycles, no motion."""
    rng = np.random.default_rng(seed)
    n = TARE + 7 * CYCLE
    alpha = 1.0 - math.exp(-2.0 * math.pi * lowpass_hz / RATE_HZ)
    lsb = 2.0 * 890.0 / 2.0**16
    x = np.round(lfilter([alpha], [1.0, alpha - 1.0], rng.normal(0.0, noise_n, n)) / lsb) * lsb
    frac = sensor_delay_s * RATE_HZ % 1.0
    y = x.copy()
    y[1:] = (1.0 - frac) * x[1:] + frac * x[:-1]
    cycle = np.full(n, -1, dtype=np.int32)
    cycle[TARE:] = np.repeat(np.arange(7), CYCLE)
    rec: Any = SimpleNamespace(signals={"force": y, "cycle": cycle}, rate_hz=RATE_HZ, tare_ticks=TARE, attrs={})
    return cast(Recording, rec)


def test_the_filters_interval_holds_it_on_most_draws() -> None:
    """The 95 % intervals of the filter and the noise hold the truth on at least 85 % of 60 draws
    of a quiet, fast load cell (0.1 N, 50 Hz: the corner shows only in the tare's 490 samples).
    While the in-trial Welch bins were each weighted as n / 128 ordinates (half-overlapping
    segments: every sample counted twice) the filter's held it on 48 of these 60 and the noise's
    on 49; 52 and 53 now."""
    cover = np.zeros(2)
    for seed in range(60):
        _, hz_lo, hz_hi, _, n_lo, n_hi = identify.load_cell_noise(
            _simulated_path(seed, 0.1, 50.0, 0.0012), list(range(7))
        )
        cover += (hz_lo <= 50.0 <= hz_hi, n_lo <= 0.1 <= n_hi)
    assert np.all(cover >= 0.85 * 60), cover


def test_the_fits_linear_detrend_is_scipys_bit_for_bit() -> None:
    """``regressions._linear_detrend`` (Welch's per-segment detrend of the in-trial spectrum) is
    ``scipy.signal.detrend(type="linear")``'s arithmetic without its checks: the same spectra to
    the last bit, on the force of a simulated path and on random walks of many scales."""
    from scipy.signal import welch

    rng = np.random.default_rng(7)
    signals = [_simulated_path(1, 0.1, 50.0, 0.0012).signals["force"][TARE : TARE + CYCLE]]
    for _ in range(40):
        n = int(rng.integers(512, 9000))
        signals.append(np.cumsum(rng.normal(size=n)) * rng.uniform(0.01, 100.0) + rng.normal(size=n))
    for x in signals:
        f0, p0 = welch(x, fs=1.0, nperseg=256, detrend="linear")
        f1, p1 = welch(x, fs=1.0, nperseg=256, detrend=regressions._linear_detrend)
        assert np.array_equal(f0, f1) and np.array_equal(p0, p1)
