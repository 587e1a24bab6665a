"""twin.motion: the gyro-anchored trunk angle identification lets the wearer follow."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exo_cli.twin.motion import MAX_DIFFERENCE_RAD, anchored_angle, cycle_boundaries

RATE = 1000.0
TARE = 2000  # ticks before the first cycle (cycle -1)
CYCLE = 8000  # 8 s stoops


def _stoops(n_cycles: int = 4, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A true angle of raised-cosine stoops, its fused measurement (a slow dynamic error that
    grows with the bend, as design/plant.md has it, plus white noise), the gyro's rate (the true
    rate with a constant bias and white noise) and the cycle column."""
    rng = np.random.default_rng(seed)
    n = TARE + n_cycles * CYCLE + 1000
    t = np.arange(n) / RATE
    cycle = np.full(n, -1)
    true = np.zeros(n)
    for c in range(n_cycles):
        a = TARE + c * CYCLE
        cycle[a : a + CYCLE] = c
        peak = math.radians(100.0 + 5.0 * rng.standard_normal())
        true[a : a + CYCLE] = 0.5 * peak * (1.0 - np.cos(2.0 * np.pi * np.arange(CYCLE) / CYCLE))
    rate = np.gradient(true, 1.0 / RATE)
    slow = math.radians(2.5) * np.sin(2.0 * np.pi * 0.11 * t + 0.7) + math.radians(1.5) * np.sin(
        2.0 * np.pi * 0.07 * t + 2.0
    )
    fused = true + slow * np.clip(true / math.radians(100.0), 0.0, 1.5) + math.radians(0.1) * rng.standard_normal(n)
    gyro = rate + math.radians(0.5) + math.radians(0.2) * rng.standard_normal(n)  # 0.5 deg/s of bias
    return t, true, fused, gyro, cycle


def _rms_deg(x: np.ndarray) -> float:
    return math.degrees(float(np.sqrt(np.mean(x**2))))


def test_the_anchored_angle_takes_out_the_fusion_error_and_the_gyro_bias() -> None:
    _, true, fused, gyro, cycle = _stoops()
    res = anchored_angle(fused, gyro, cycle, RATE)
    inside = cycle >= 0
    assert res.used and res.anchors == 5
    assert _rms_deg((fused - true)[inside]) > 1.0  # what the fused angle is off by
    assert _rms_deg((res.angle_rad - true)[inside]) < 0.1
    # what it reports having taken out is the fused angle's error
    assert math.degrees(res.rms_difference_rad) == pytest.approx(_rms_deg((fused - true)[inside]), rel=0.1)


def test_outside_the_cycles_the_fused_angle_is_kept_and_the_inputs_are_untouched() -> None:
    _, _, fused, gyro, cycle = _stoops()
    before = (fused.copy(), gyro.copy())
    res = anchored_angle(fused, gyro, cycle, RATE)
    np.testing.assert_array_equal(res.angle_rad[:TARE], fused[:TARE])  # the tare
    end = int(np.flatnonzero(cycle >= 0)[-1]) + 1
    np.testing.assert_array_equal(res.angle_rad[end + 1 :], fused[end + 1 :])
    np.testing.assert_array_equal(fused, before[0])
    np.testing.assert_array_equal(gyro, before[1])


def test_a_rate_in_the_wrong_unit_keeps_the_fused_angle_and_says_why() -> None:
    _, _, fused, gyro, cycle = _stoops()
    res = anchored_angle(fused, np.degrees(gyro), cycle, RATE)  # deg/s written as rad/s
    assert not res.used and "trunk_velocity" in res.reason
    assert res.rms_difference_rad > MAX_DIFFERENCE_RAD
    np.testing.assert_array_equal(res.angle_rad, fused)


@pytest.mark.parametrize(
    ("cycle", "words"),
    [(np.full(5000, -1), "fewer than two"), (np.zeros(5000, dtype=int), None)],
    ids=["no cycle", "one cycle"],
)
def test_without_two_anchors_the_fused_angle_is_kept(cycle: np.ndarray, words: str | None) -> None:
    fused = np.linspace(0.0, 1.0, cycle.size)
    res = anchored_angle(fused, np.zeros(cycle.size), cycle, RATE)
    if words is None:  # one cycle: its start and its end are two anchors
        assert res.anchors == 2
        return
    assert not res.used and words in res.reason
    np.testing.assert_array_equal(res.angle_rad, fused)


def test_a_non_finite_rate_keeps_the_fused_angle() -> None:
    _, _, fused, gyro, cycle = _stoops(2)
    gyro[TARE + 100] = np.nan
    res = anchored_angle(fused, gyro, cycle, RATE)
    assert not res.used and "finite" in res.reason


def test_cycle_boundaries_are_the_starts_and_the_end_of_the_last() -> None:
    cycle = np.array([-1, -1, 0, 0, 0, 1, 1, 2, 2, 2, -1, -1])
    assert cycle_boundaries(cycle).tolist() == [2, 5, 7, 10]
    assert cycle_boundaries(np.array([-1, -1])).size == 0


def test_mismatched_inputs_are_refused() -> None:
    with pytest.raises(ValueError, match="same length"):
        anchored_angle(np.zeros(10), np.zeros(9), np.zeros(10), RATE)
