"""The metric functions on synthetic signals whose answers are known in closed form
(design/metrics.md definitions)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy.signal import savgol_filter

from exo_cli import analysis as xa
from exo_cli.analysis.hysteresis import (
    segment_hysteresis,
    segment_savgol_derivative,
    smoothing_window,
)
from exo_cli.analysis.linearity import Moments

# --- tracking -----------------------------------------------------------------------------------


def sinusoidal_error(amplitude: float, n_periods: int = 7, n: int = 7000) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) / n * n_periods * 2 * np.pi  # whole periods, equally spaced
    ref = 150.0 + 50.0 * np.sin(0.5 * t)
    return ref + amplitude * np.sin(t), ref


def test_sinusoidal_error_has_rms_a_over_sqrt2() -> None:
    a = 4.2
    force, ref = sinusoidal_error(a)
    assert xa.rmse_n(force, ref) == pytest.approx(a / math.sqrt(2), rel=1e-12)
    assert xa.bias_n(force, ref) == pytest.approx(0.0, abs=1e-12)
    assert xa.max_abs_error_n(force, ref) == pytest.approx(a, rel=1e-6)
    assert xa.mae_n(force, ref) == pytest.approx(2 * a / math.pi, rel=1e-4)  # mean |sin| = 2/pi
    assert xa.peak_ref_n(ref) == pytest.approx(200.0, rel=1e-6)
    assert xa.rmse_pct_peak(force, ref) == pytest.approx(100 * a / math.sqrt(2) / 200, rel=1e-6)


def test_constant_offset_is_bias_and_rms() -> None:
    ref = np.linspace(0, 100, 1001)
    m = xa.tracking_metrics(ref - 3.0, ref)
    assert m["bias_n"] == pytest.approx(-3.0)
    assert m["rmse_n"] == pytest.approx(3.0)
    assert m["mae_n"] == pytest.approx(3.0)


def test_dataframe_uses_only_samples_inside_complete_cycles() -> None:
    a = 2.0
    force, ref = sinusoidal_error(a)
    cycle = np.repeat(np.arange(7), 1000).astype(np.int32)
    # outside the cycles (-1) and in a cut cycle (7): huge errors that must not count
    extra = 500
    df = pd.DataFrame(
        {
            "force": np.concatenate([[1e4] * extra, force, [1e4] * extra]),
            "force_ref": np.concatenate([[0.0] * extra, ref, [0.0] * extra]),
            "cycle": np.concatenate([[-1] * extra, cycle, [7] * extra]),
        }
    )
    df.attrs["complete_cycles"] = list(range(7))
    assert xa.rmse_n(df) == pytest.approx(a / math.sqrt(2), rel=1e-12)
    assert xa.rmse_n(df) == pytest.approx(xa.rmse_n(force, ref), rel=1e-12)


def test_segment_sums_equal_direct_computation() -> None:
    from exo_cli.analysis.tracking import TrackingSums, segment_tracking

    rng = np.random.default_rng(0)
    f, r = rng.normal(100, 20, 3000), rng.normal(100, 20, 3000)
    starts = np.array([0, 700, 1900])
    parts = segment_tracking(f, r, starts)
    assert parts[1].metrics()["rmse_n"] == pytest.approx(xa.rmse_n(f[700:1900], r[700:1900]))
    assert parts[2].metrics()["max_abs_error_n"] == pytest.approx(xa.max_abs_error_n(f[1900:], r[1900:]))
    total = parts[0] + parts[1] + parts[2]
    assert total.metrics() == pytest.approx(TrackingSums.from_arrays(f, r).metrics())


# --- linearity ----------------------------------------------------------------------------------


def test_exact_linear_relation_has_r2_one() -> None:
    x = np.linspace(0.0, 0.97, 500)
    fit = xa.fit_line(x, 3.5 + 180.0 * x)
    assert fit.slope_n == pytest.approx(180.0, rel=1e-12)
    assert fit.intercept_n == pytest.approx(3.5, rel=1e-10)
    assert fit.r2 == pytest.approx(1.0, abs=1e-12)


def test_spring_fit_regresses_on_sin_theta() -> None:
    theta = np.linspace(0.0, 1.8, 900)  # beyond 90 deg: sin folds back, still exact
    fit = xa.spring_fit(theta, 200.0 * np.sin(theta) - 1.25)
    assert (fit.slope_n, fit.intercept_n, fit.r2) == pytest.approx((200.0, -1.25, 1.0))


def test_noisy_fit_r2_matches_textbook_formula() -> None:
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 1, 2000)
    y = 190 * x + 4 + rng.normal(0, 10, x.size)
    fit = xa.fit_line(x, y)
    slope, intercept = np.polyfit(x, y, 1)
    r2 = 1 - np.sum((y - (slope * x + intercept)) ** 2) / np.sum((y - y.mean()) ** 2)
    assert (fit.slope_n, fit.intercept_n, fit.r2) == pytest.approx((slope, intercept, r2), rel=1e-10)
    assert 0.8 < fit.r2 < 0.99


def test_slope_ratio_and_deviation_from_design() -> None:
    theta = np.linspace(0.05, 1.7, 1000)
    lin = xa.linearity_metrics(theta, 190.0 * np.sin(theta) + 2.0, 200.0 * np.sin(theta), design_stiffness_n=200.0)
    assert lin["slope_ratio"] == pytest.approx(0.95)
    assert lin["slope_deviation_pct"] == pytest.approx(-5.0)
    assert lin["force"]["intercept_n"] == pytest.approx(2.0)
    assert lin["force_ref"]["r2"] == pytest.approx(1.0)


def test_moments_pool_exactly_like_concatenation() -> None:
    rng = np.random.default_rng(2)
    xs = [rng.uniform(0, 1, n) for n in (1000, 37, 5000)]
    ys = [150 * x + rng.normal(5, 3, x.size) for x in xs]
    pooled = Moments() + Moments.from_arrays(xs[0], ys[0]) + Moments.from_arrays(xs[1], ys[1])
    pooled = pooled + Moments.from_arrays(xs[2], ys[2])
    direct = xa.fit_line(np.concatenate(xs), np.concatenate(ys))
    got = pooled.fit()
    assert (got.slope_n, got.intercept_n, got.r2) == pytest.approx(
        (direct.slope_n, direct.intercept_n, direct.r2), rel=1e-12
    )
    shared = Moments.from_shared_x(xs[2], ys[2])[0].fit()
    assert shared.slope_n == pytest.approx(Moments.from_arrays(xs[2], ys[2]).fit().slope_n, rel=1e-11)


@pytest.mark.parametrize(
    ("config", "expected", "noted"),
    [
        ({"protocol": {"controller": {"impedance": {"stiffness_n": 180.0}}}}, 180.0, False),
        ({"controller": {"impedance": {"stiffness_n": 150}}}, 150.0, False),
        (
            {"protocol": {"controller": {"impedance": {"stiffness_n": None, "stiffness_nm": 6.0, "r1_m": 0.03}}}},
            200.0,
            False,
        ),
        ({"plant": {}}, 200.0, True),
        ("not json", 200.0, True),
    ],
)
def test_design_stiffness_from_config(config: object, expected: float, noted: bool) -> None:
    import json

    value, note = xa.design_stiffness(config if isinstance(config, str) else json.dumps(config))
    assert value == pytest.approx(expected)
    assert (note is not None) == noted


# --- hysteresis ---------------------------------------------------------------------------------


@pytest.mark.parametrize("direction", [1, -1])
def test_ellipse_loop_area_is_pi_a_b(direction: int) -> None:
    a, b, n = 80.0, 0.6, 4000  # N, A
    t = direction * np.linspace(0, 2 * np.pi, n, endpoint=False)
    force, current = 100 + a * np.cos(t), 2.0 + b * np.sin(t)
    # the trapezoid rule on the closed polygon: pi a b * sin(2 pi / n) / (2 pi / n)
    assert xa.loop_area_an(force, current) == pytest.approx(math.pi * a * b, rel=1e-5)
    assert xa.cycle_hysteresis(force, current)["loop_area_an"] == pytest.approx(math.pi * a * b, rel=1e-5)


def test_open_curve_is_closed_last_to_first() -> None:
    # a triangle (0,0) -> (10,0) -> (10,1): closing back to (0,0) makes area 5
    assert xa.loop_area_an([0.0, 10.0, 10.0], [0.0, 0.0, 1.0]) == pytest.approx(5.0)


def branch_cycle(gap: float, loading_higher: bool, n: int = 8000) -> tuple[np.ndarray, np.ndarray]:
    """Force rising 0 -> 200 N then falling back; the current on one branch offset by gap."""
    up = np.linspace(0.0, 200.0, n // 2, endpoint=False)
    force = np.concatenate([up, 200.0 - up])
    base = 0.5 + 0.02 * force
    rising = np.arange(n) < n // 2
    high = rising if loading_higher else ~rising
    return force, base + np.where(high, gap, 0.0)


@pytest.mark.parametrize("loading_higher", [True, False])
def test_known_branch_gap(loading_higher: bool) -> None:
    gap = 0.35
    force, current = branch_cycle(gap, loading_higher)
    h = xa.cycle_hysteresis(force, current, rate_hz=1000.0)
    assert h["max_branch_gap_a"] == pytest.approx(gap, rel=1e-9)
    assert h["higher_branch"] == ("loading" if loading_higher else "unloading")
    assert h["bins_used"] == xa.N_BINS
    # ratio of means (metrics.md): mean over the bins of (base + gap) over the mean of base,
    # base at each bin's mean force
    edges = np.linspace(20.0, 180.0, xa.N_BINS + 1)  # 10 % .. 90 % of 0 .. 200 N
    centers = 0.5 * (edges[1:] + edges[:-1])
    expected = np.mean(0.5 + 0.02 * centers + gap) / np.mean(0.5 + 0.02 * centers)
    assert h["branch_ratio"] == pytest.approx(expected, rel=1e-4)
    assert h["branch_ratio"] > 1.0
    # the loop area of this parallelogram-like loop: gap x force span
    assert h["loop_area_an"] == pytest.approx(gap * 200.0, rel=2e-3)


def test_branch_ratio_is_a_ratio_of_means_not_exploded_by_a_lower_branch_near_zero() -> None:
    """metrics.md: the higher branch's mean over the lower branch's mean over the same bins. A
    lower branch that nears zero in a few bins (here 1e-4 A in the lowest two) made the old mean
    of per-bin ratios explode (about 1000 from those two bins alone); the ratio of means stays
    at the closed-form value."""
    gap = 0.35
    force, current = branch_cycle(gap, True)
    edges = np.linspace(20.0, 180.0, xa.N_BINS + 1)
    low_branch = np.arange(force.size) >= force.size // 2
    near_zero = low_branch & (force >= edges[0]) & (force < edges[2])
    current = np.where(low_branch, 0.5 + 0.02 * force, current)
    current[near_zero] = 1e-4
    h = xa.cycle_hysteresis(force, current)
    centers = 0.5 * (edges[1:] + edges[:-1])
    low = 0.5 + 0.02 * centers
    low[:2] = 1e-4
    high = 0.5 + 0.02 * centers + gap
    assert h["bins_used"] == xa.N_BINS
    assert h["branch_ratio"] == pytest.approx(high.mean() / low.mean(), rel=1e-3)
    assert h["branch_ratio"] < 2.0  # the mean of bin ratios would be above 200
    assert np.mean(high / low) > 200.0


def test_pooled_branch_ratio_is_the_ratio_of_pooled_branch_means() -> None:
    """Pooled over cycles: the branch means over all cycles' bins, then their ratio (not the
    mean of the per-cycle ratios)."""
    (f1, i1), (f2, i2) = branch_cycle(0.1, True), branch_cycle(1.0, True)
    blocks = [xa.cycle_hysteresis(f1, i1), xa.cycle_hysteresis(f2, 4.0 * i2)]  # the second 4x the current
    pooled = xa.aggregate_hysteresis(blocks)
    edges = np.linspace(20.0, 180.0, xa.N_BINS + 1)
    base = np.mean(0.5 + 0.02 * 0.5 * (edges[1:] + edges[:-1]))
    expected = (base + 0.1 + 4.0 * (base + 1.0)) / (base + 4.0 * base)
    assert pooled["branch_ratio"] == pytest.approx(expected, rel=1e-3)
    assert pooled["branch_ratio"] != pytest.approx(np.mean([b["branch_ratio"] for b in blocks]), rel=1e-3)


def test_branch_bins_skip_the_range_outside_10_90_percent() -> None:
    force, current = branch_cycle(0.2, True)
    current = current.copy()
    current[force < 19.0] += 50.0  # below 10 % of the range: must not enter any bin
    current[force > 181.0] += 50.0
    h = xa.cycle_hysteresis(force, current)
    assert h["max_branch_gap_a"] == pytest.approx(0.2, rel=1e-9)


def test_savgol_derivative_equals_scipy() -> None:
    rng = np.random.default_rng(3)
    for n, w in [(8000, 101), (300, 101), (101, 101), (9, 5)]:
        y = 100 * np.sin(np.linspace(0, 5, n)) + rng.normal(0, 1, n)
        ref = savgol_filter(y, w, 2, deriv=1, mode="interp")
        np.testing.assert_allclose(xa.savgol_derivative(y, w), ref, rtol=0, atol=1e-9)


def test_segment_derivative_is_per_cycle_scipy_smoothing() -> None:
    rng = np.random.default_rng(4)
    parts = [150 * np.sin(np.linspace(0, np.pi, n)) + rng.normal(0, 2, n) for n in (8000, 8000, 4000, 60)]
    y = np.concatenate(parts)
    starts = np.cumsum([0, *[p.size for p in parts[:-1]]])
    got = segment_savgol_derivative(y, starts, smoothing_window(1000.0))
    expected = np.concatenate(
        [savgol_filter(p, 101 if p.size >= 101 else 59, 2, deriv=1, mode="interp") for p in parts]
    )
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-8)
    assert smoothing_window(1000.0) == 101


def test_segment_hysteresis_equals_cycle_by_cycle() -> None:
    cycles = [branch_cycle(g, True, n=6000) for g in (0.1, 0.3, 0.5)]
    force = np.concatenate([c[0] for c in cycles])
    current = np.concatenate([c[1] for c in cycles])
    together = segment_hysteresis(force, current, np.array([0, 6000, 12000]))
    for block, (f, i) in zip(together, cycles, strict=True):
        alone = xa.cycle_hysteresis(f, i)
        for key in ("loop_area_an", "max_branch_gap_a", "branch_ratio"):
            assert block[key] == pytest.approx(alone[key], rel=1e-9)
    agg = xa.aggregate_hysteresis(together)
    assert agg["max_branch_gap_a"] == pytest.approx(0.3, rel=1e-9)  # mean of the cycles' gaps
    assert agg["loop_area_an_sd"] == pytest.approx(np.std([0.1 * 200, 0.3 * 200, 0.5 * 200], ddof=1), rel=5e-3)
    assert agg["higher_branch"] == "loading"


def test_flat_cycle_has_no_branch_numbers() -> None:
    h = xa.cycle_hysteresis(np.full(500, 10.0), np.full(500, 1.0))
    assert h["max_branch_gap_a"] is None and h["higher_branch"] is None
    assert h["loop_area_an"] == pytest.approx(0.0)
