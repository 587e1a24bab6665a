"""Cycle splitting, complete-cycle detection and 0-100 % resampling (design/metrics.md)."""

from __future__ import annotations

import numpy as np
import pytest

from exo_cli import analysis as xa


def cycle_column(lengths: list[int], lead: int = 5, tail: int = 5) -> np.ndarray:
    parts = [np.full(lead, -1)] + [np.full(n, k) for k, n in enumerate(lengths)]
    return np.concatenate([*parts, np.full(tail, -1)]).astype(np.int32)


def test_resampled_ramp_is_the_percent_grid() -> None:
    t = np.sort(np.random.default_rng(0).uniform(3.0, 11.0, 700))  # uneven sampling
    t[0], t[-1] = 3.0, 11.0
    values = 2.0 * (t - 3.0) / 8.0 * 100.0  # 2 x percent of the cycle
    got = xa.resample_cycle(values, t)
    assert got.shape == (xa.N_POINTS,) == (101,)
    np.testing.assert_allclose(got, 2.0 * np.linspace(0, 100, 101), rtol=0, atol=1e-9)


def test_resampled_sine_and_more_points() -> None:
    t = np.linspace(0.0, 8.0, 8001)
    got = xa.resample_cycle(np.sin(2 * np.pi * t / 8.0), t, n_points=201)
    np.testing.assert_allclose(got, np.sin(2 * np.pi * np.linspace(0, 1, 201)), atol=1e-6)


def test_mean_sd_across_cycles_of_scaled_shapes() -> None:
    shape = np.sin(np.linspace(0, np.pi, 801))  # 8 samples per percent: grid points are samples
    amps = np.array([180.0, 200.0, 220.0, 205.0])
    values = np.concatenate([a * shape for a in amps])
    starts = np.arange(4) * 801
    pct, matrix = xa.resample_cycles(values, starts)
    mean, sd = xa.mean_sd(matrix)
    grid = np.sin(np.linspace(0, np.pi, 101))
    np.testing.assert_allclose(mean, amps.mean() * grid, atol=1e-9)
    np.testing.assert_allclose(sd, amps.std(ddof=1) * grid, atol=1e-9)
    assert pct[0] == 0.0 and pct[-1] == 100.0


def test_spans_and_complete_cycles_of_a_finished_trial() -> None:
    c = cycle_column([10, 12, 8])
    spans = xa.cycle_spans(c)
    assert spans.ids.tolist() == [0, 1, 2]
    assert spans.counts.tolist() == [10, 12, 8]
    assert spans.first.tolist() == [5, 15, 27] and spans.contiguous
    assert xa.complete_cycles(c, "complete") == ([0, 1, 2], [])


def test_running_file_cut_inside_its_last_cycle() -> None:
    c = cycle_column([10, 12, 8], tail=0)[:-3]  # the writer died inside cycle 2
    assert xa.complete_cycles(c, "running") == ([0, 1], [2])
    # ... but a running file that got past its last cycle keeps it
    assert xa.complete_cycles(cycle_column([10, 12], tail=2), "running") == ([0, 1], [])


def test_aborted_trial_drops_the_cycle_the_stop_fell_in() -> None:
    c = cycle_column([10, 10, 10], lead=5, tail=0)
    c[30:] = -1  # ramp-down after a stop at sample 28, inside cycle 2 (samples 25..34)
    assert xa.complete_cycles(c, "aborted", stop_tick=28) == ([0, 1], [2])
    assert xa.complete_cycles(c, "aborted", stop_tick=None) == ([0, 1, 2], [])


def test_cycles_out_of_order_are_grouped_by_index() -> None:
    c = np.array([-1, 0, 0, 1, 1, 0, 2, 2, -1], dtype=np.int32)
    spans = xa.cycle_spans(c)
    assert spans.ids.tolist() == [0, 1, 2] and not spans.contiguous
    assert spans.counts.tolist() == [3, 2, 2]
    index, ids, starts = xa.select_cycles(c, [0, 2])
    assert index.tolist() == [1, 2, 5, 6, 7] and ids.tolist() == [0, 2]
    assert starts.tolist() == [0, 3]


def test_split_cycles_of_arrays() -> None:
    c = cycle_column([3, 4])
    x = np.arange(c.size, dtype=float)
    parts = xa.split_cycles(x, cycle=c)
    assert list(parts) == [0, 1]
    assert parts[1][0].tolist() == [8.0, 9.0, 10.0, 11.0]


@pytest.mark.parametrize("n", [0, 1])
def test_degenerate_cycles(n: int) -> None:
    out = xa.resample_cycle(np.ones(n))
    assert out.shape == (101,)


def test_rig_timing_summary() -> None:
    """Control-period statistics (metrics.md "Trial health"): 1 ms ticks, twenty 3 ms ticks
    (0.2 %: the 99.9th percentile falls among them, the 99th does not)."""
    period = np.full(10_000, 0.001)
    period[::500] = 0.003
    lateness = np.zeros(10_000)
    lateness[::500] = 0.002  # started 2 ms after its deadline: more than one period late
    s = xa.timing_summary(period, 1000.0, lateness)
    assert s["period_median_s"] == pytest.approx(0.001)
    assert s["period_max_s"] == pytest.approx(0.003)
    assert s["period_p99_9_s"] == pytest.approx(0.003)
    assert s["period_p99_s"] == pytest.approx(0.001)
    assert s["late_ticks"] == 20
    assert xa.timing_summary(period, 1000.0)["late_ticks"] == 20  # from the periods alone
