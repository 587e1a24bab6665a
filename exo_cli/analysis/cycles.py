"""Stoop cycles: split a trial by its ``cycle`` column, tell complete cycles from cut ones, and
resample each cycle onto 0-100 % of its own duration (design/metrics.md, paper Fig. 13).

A cycle is *complete* when the trial moved past it:
- ``status == "complete"``: the trial ran to its end, so every cycle present is complete;
- ``status == "running"`` (the writer died): a cycle is complete when at least one sample follows
  its last sample (the runner had moved on to the next cycle or to the closing stand-still); the
  last cycle of a file that ends inside it may be cut and is left out;
- ``status == "aborted"``: as for ``running``, and the cycle must also have ended before the
  stop, i.e. before the tick of the file's last event (the stop that aborted it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from exo_cli.analysis._common import FloatArray, as_array, is_frame

#: the default number of points of a resampled cycle, 0, 1, ..., 100 % (metrics.md: >= 101)
N_POINTS = 101


@dataclass(frozen=True)
class CycleSpans:
    """Where each cycle present in a trial lies: ``ids[k]`` spans sample indices ``first[k]`` to
    ``last[k]`` (inclusive) and holds ``counts[k]`` samples."""

    ids: NDArray[np.int64]
    first: NDArray[np.int64]
    last: NDArray[np.int64]
    counts: NDArray[np.int64]

    @property
    def contiguous(self) -> bool:
        """True when each cycle's samples are one unbroken, ordered run (the normal case)."""
        return bool(np.all(self.last - self.first + 1 == self.counts)) and bool(np.all(self.first[1:] > self.last[:-1]))


def cycle_spans(cycle: ArrayLike) -> CycleSpans:
    """The cycles present in a ``cycle`` column (values >= 0), from its runs of equal values:
    O(n), no sort in the normal case (each cycle one run, in increasing order)."""
    c = np.asarray(cycle)
    n = c.size
    empty = np.zeros(0, dtype=np.int64)
    if n == 0:
        return CycleSpans(empty, empty, empty, empty)
    change = np.flatnonzero(c[1:] != c[:-1]) + 1
    run_start = np.concatenate(([0], change)).astype(np.int64)
    run_stop = np.concatenate((change, [n])).astype(np.int64)
    values = c[run_start].astype(np.int64)
    keep = values >= 0
    rs, re_, rv = run_start[keep], run_stop[keep], values[keep]
    if rv.size == 0:
        return CycleSpans(empty, empty, empty, empty)
    if np.all(np.diff(rv) > 0):
        return CycleSpans(rv, rs, re_ - 1, re_ - rs)
    # a cycle split into several runs, or cycles out of order: group the runs by value
    ids, inverse = np.unique(rv, return_inverse=True)
    first = np.full(ids.size, np.iinfo(np.int64).max, dtype=np.int64)
    last = np.full(ids.size, -1, dtype=np.int64)
    counts = np.zeros(ids.size, dtype=np.int64)
    np.minimum.at(first, inverse, rs)
    np.maximum.at(last, inverse, re_ - 1)
    np.add.at(counts, inverse, re_ - rs)
    return CycleSpans(ids, first, last, counts)


def complete_cycles(
    cycle: ArrayLike,
    status: str = "complete",
    stop_tick: int | None = None,
    spans: CycleSpans | None = None,
) -> tuple[list[int], list[int]]:
    """``(complete, incomplete)`` cycle ids of a trial (rules in the module docstring).

    ``stop_tick`` is the sample index at which an ``aborted`` trial stopped (its last event's
    tick), if known; ``spans`` saves recomputing :func:`cycle_spans`."""
    c = np.asarray(cycle)
    spans = cycle_spans(c) if spans is None else spans
    if status == "complete":
        ok = np.ones(spans.ids.size, dtype=bool)
    else:
        ok = spans.last < c.size - 1  # the trial moved past the cycle's last sample
        if status == "aborted" and stop_tick is not None:
            ok &= spans.last < stop_tick
    return [int(i) for i in spans.ids[ok]], [int(i) for i in spans.ids[~ok]]


def select_cycles(
    cycle: ArrayLike, ids: ArrayLike, spans: CycleSpans | None = None
) -> tuple[NDArray[np.intp], NDArray[np.int64], NDArray[np.intp]]:
    """Indices of the samples of cycles ``ids``, grouped by cycle in increasing id order.

    Returns ``(index, ids, starts)``: ``signal[index]`` holds those samples cycle after cycle and
    ``starts[k]`` is where cycle ``ids[k]`` begins in it (for ``np.add.reduceat``). Cycles with
    no sample are left out of the returned ids."""
    c = np.asarray(cycle)
    spans = cycle_spans(c) if spans is None else spans
    want = np.isin(spans.ids, np.asarray(ids, dtype=np.int64))
    if not want.any():
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.int64), np.zeros(0, np.intp)
    sel_ids = spans.ids[want]
    counts = spans.counts[want]
    starts = np.concatenate(([0], np.cumsum(counts)[:-1])).astype(np.intp)
    if spans.contiguous:
        first = spans.first[want]
        if np.all(first[1:] == spans.last[want][:-1] + 1):  # back to back: one range
            return np.arange(first[0], first[0] + counts.sum(), dtype=np.intp), sel_ids, starts
        index = np.concatenate([np.arange(a, a + k) for a, k in zip(first, counts, strict=True)])
        return index.astype(np.intp), sel_ids, starts
    mask = np.isin(c, sel_ids)
    index = np.flatnonzero(mask)
    order = np.argsort(c[index], kind="stable")
    return index[order].astype(np.intp), sel_ids, starts


def split_cycles(data: Any, *arrays: ArrayLike, cycle: ArrayLike | None = None) -> dict[int, Any]:
    """Split into cycles: ``split_cycles(df)`` gives ``{cycle_id: sub-DataFrame}`` of the complete
    cycles; ``split_cycles(a, b, cycle=c)`` gives ``{cycle_id: (a_k, b_k)}`` for ``c >= 0``."""
    if is_frame(data):
        from exo_cli.analysis._common import analysed_rows

        df = data[analysed_rows(data)]
        return {int(k): g for k, g in df.groupby("cycle", sort=True)}
    if cycle is None:
        raise TypeError("split_cycles(arrays...) needs cycle=")
    spans = cycle_spans(cycle)
    index, ids, starts = select_cycles(cycle, spans.ids)
    cols = [np.asarray(a)[index] for a in (data, *arrays)]
    stops = np.append(starts[1:], index.size)
    return {int(i): tuple(col[s:e] for col in cols) for i, s, e in zip(ids, starts, stops, strict=True)}


def resample_cycle(values: ArrayLike, time: ArrayLike | None = None, n_points: int = N_POINTS) -> FloatArray:
    """One cycle resampled onto ``n_points`` equally spaced points from 0 to 100 % of its own
    duration, by linear interpolation (metrics.md). Time runs from the cycle's first sample to
    its last; without ``time`` the samples are taken as equally spaced."""
    v = as_array(values)
    if v.size == 0:
        return np.full(n_points, np.nan)
    if v.size == 1:
        return np.full(n_points, v[0])
    t = np.arange(v.size, dtype=np.float64) if time is None else as_array(time)
    span = t[-1] - t[0]
    pct = 100.0 * (t - t[0]) / span if span > 0 else np.linspace(0.0, 100.0, v.size)
    return np.interp(np.linspace(0.0, 100.0, n_points), pct, v)


def resample_cycles(
    values: ArrayLike,
    starts: ArrayLike,
    time: ArrayLike | None = None,
    n_points: int = N_POINTS,
) -> tuple[FloatArray, FloatArray]:
    """Resample consecutive cycles (``values`` cut at ``starts``) onto 0-100 %.

    Returns ``(percent, matrix)`` with ``matrix[k]`` the k-th cycle on the ``percent`` grid."""
    v = as_array(values)
    st = np.asarray(starts, dtype=np.intp)
    stops = np.append(st[1:], v.size)
    t = None if time is None else as_array(time)
    rows = [resample_cycle(v[s:e], None if t is None else t[s:e], n_points) for s, e in zip(st, stops, strict=True)]
    matrix = np.vstack(rows) if rows else np.zeros((0, n_points))
    return np.linspace(0.0, 100.0, n_points), matrix


def mean_sd(matrix: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Mean and sample standard deviation (ddof = 1) across cycles (rows) at each % point; the
    SD is NaN with fewer than two cycles."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape[0] == 0:
        nan = np.full(m.shape[1], np.nan)
        return nan, nan.copy()
    mean = m.mean(axis=0)
    sd = m.std(axis=0, ddof=1) if m.shape[0] > 1 else np.full(m.shape[1], np.nan)
    return mean, sd


def cycle_mean_sd(df: Any, column: str, n_points: int = N_POINTS) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(percent, mean, sd)`` of a DataFrame column across its complete cycles (Fig. 13)."""
    parts = split_cycles(df)
    rows = [resample_cycle(g[column].to_numpy(), g["time"].to_numpy(), n_points) for g in parts.values()]
    matrix = np.vstack(rows) if rows else np.zeros((0, n_points))
    mean, sd = mean_sd(matrix)
    return np.linspace(0.0, 100.0, n_points), mean, sd
