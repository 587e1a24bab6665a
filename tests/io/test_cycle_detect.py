"""Cycles from the trunk angle (exo_cli.io.cycle_detect): thresholds with hysteresis, the
flexion/extension split at the peak, cut excursions left out."""

from __future__ import annotations

import numpy as np
import pytest

from exo_cli.analysis.cycles import cycle_spans
from exo_cli.io.cycle_detect import detect_cycles, phase_from_peak

RATE = 1000


def stoops(peaks: list[float], rest_s: float = 1.0, period_s: float = 8.0, noise: float = 0.0) -> np.ndarray:
    """Raised-cosine stoops with ``rest_s`` of standing before, between and after them."""
    rng = np.random.default_rng(0)
    u = np.arange(int(period_s * RATE)) / (period_s * RATE)
    parts = [np.zeros(int(rest_s * RATE))]
    for p in peaks:
        parts += [0.5 * p * (1 - np.cos(2 * np.pi * u)), np.zeros(int(rest_s * RATE))]
    a = np.concatenate(parts)
    return a + noise * rng.standard_normal(a.size)


def test_finds_each_stoop_with_its_peak() -> None:
    angle = stoops([1.8, 1.6, 1.9])
    cycle, phase = detect_cycles(angle, high_rad=0.5, low_rad=0.05)
    spans = cycle_spans(cycle)
    assert list(spans.ids) == [0, 1, 2]
    # the raised cosine reaches 0.05 rad at u = acos(1 - 0.1/p)/(2 pi) of the 8 s period
    for k, p in enumerate([1.8, 1.6, 1.9]):
        start_expected = 1000 + k * 9000 + np.arccos(1 - 0.1 / p) / (2 * np.pi) * 8000
        assert abs(spans.first[k] - start_expected) <= 1.5
        seg = slice(spans.first[k], spans.last[k] + 1)
        peak = spans.first[k] + int(np.argmax(angle[seg]))
        assert np.all(phase[spans.first[k] : peak + 1] == 0)
        assert np.all(phase[peak + 1 : spans.last[k] + 1] == 1)
        assert abs(peak - (1000 + k * 9000 + 4000)) <= 1
    assert np.all(phase[cycle < 0] == -1)


def test_noise_at_the_thresholds_does_not_split_cycles() -> None:
    """Noise of 0.03 rad makes the angle cross each threshold many times (hysteresis holds)."""
    angle = stoops([1.8, 1.7], noise=0.03)
    crossings = np.count_nonzero(np.diff((angle > 0.5).astype(int)) != 0)
    assert crossings > 4  # the plain threshold would see extra cycles
    cycle, _ = detect_cycles(angle, high_rad=0.5, low_rad=0.1)
    assert list(cycle_spans(cycle).ids) == [0, 1]


def test_cut_excursions_and_blips_are_not_cycles() -> None:
    angle = stoops([1.8, 1.8, 1.8], rest_s=0.5)
    cut = angle[3000:-3000]  # starts inside the first stoop, ends inside the last
    cycle, _ = detect_cycles(cut, high_rad=0.5, low_rad=0.05)
    assert list(cycle_spans(cycle).ids) == [0]
    blip = np.zeros(5000)
    blip[2000:2200] = 0.8  # 0.2 s above threshold: a bump, not a stoop
    cycle, _ = detect_cycles(blip, 0.5, 0.05, min_samples=RATE)
    assert np.all(cycle == -1)


def test_bad_thresholds() -> None:
    with pytest.raises(ValueError):
        detect_cycles(np.zeros(10), 0.1, 0.2)


def test_phase_from_peak_matches_detection() -> None:
    angle = stoops([1.5, 1.7])
    cycle, phase = detect_cycles(angle, 0.5, 0.05)
    np.testing.assert_array_equal(phase_from_peak(angle, cycle), phase)


def test_phase_from_peak_of_split_cycles() -> None:
    """A cycle in two runs (not contiguous) takes the general path and gives the same split."""
    angle = np.array([0.0, 1.0, 2.0, 0.5, 9.0, 1.0, 3.0, 0.5])
    cycle = np.array([0, 0, 0, 1, -1, 0, 1, 1])
    phase = phase_from_peak(angle, cycle)
    np.testing.assert_array_equal(phase, [0, 0, 0, 0, -1, 1, 0, 1])
