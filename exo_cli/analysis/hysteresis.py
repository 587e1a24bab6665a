"""Bowden-cable transmission hysteresis (design/metrics.md "Transmission hysteresis"; paper
Fig. 11): the closed curve of ``motor_current`` (y, A) against ``force`` (x, N), cycle by cycle.

- ``loop_area_an`` = |closed line integral of y dx| by the trapezoid rule, closing the curve from
  the last sample back to the first (A N).
- Branches: *loading* where the smoothed force rises, *unloading* where it falls. Smoothing: the
  Savitzky-Golay first derivative, window :data:`SMOOTH_WINDOW_S` (0.1 s: 101 samples at 1 kHz),
  polynomial order 2, edges fitted as scipy's ``savgol_filter(..., mode="interp")`` does;
  :func:`savgol_derivative` computes exactly that in O(n) (tested against scipy) because scipy's
  version costs 0.6 ms per 8 s cycle and 0.8 s of import, more than the rest of the analysis.
- :data:`N_BINS` equal force bins between 10 % and 90 % of the cycle's force range; per bin the
  mean current of each branch (bins where either branch has no sample are left out);
  ``max_branch_gap_a`` = the largest |loading - unloading| bin difference; ``higher_branch`` =
  the branch with the larger mean over the bins; ``branch_ratio`` = the higher branch's mean
  current over the lower branch's, both averaged over the same bins (a ratio of means: a lower
  branch near zero in a few bins cannot blow it up; None when the lower mean is <= 0). Pooled
  over cycles it is the ratio of the branch means over all cycles' bins.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from exo_cli.analysis._common import FloatArray, as_array, columns, is_frame, num

#: Savitzky-Golay smoothing window (s) for telling the branches apart
SMOOTH_WINDOW_S = 0.1
#: Savitzky-Golay polynomial order
SMOOTH_POLYORDER = 2
#: number of equal force bins between BIN_LO and BIN_HI of the cycle's force range
N_BINS = 20
BIN_LO = 0.10
BIN_HI = 0.90

LOADING = "loading"
UNLOADING = "unloading"
CYCLE_KEYS = ("loop_area_an", "max_branch_gap_a", "branch_ratio", "higher_branch")


def loop_area_an(force: Any, current: ArrayLike | None = None) -> float:
    """|closed line integral of current d(force)| over one closed curve, trapezoid rule, closed
    from the last sample back to the first (A N; metrics.md). An ellipse x = a cos t,
    y = b sin t gives pi a b. A DataFrame must hold one cycle (select it first)."""
    if is_frame(force):
        cycles: Any = np.unique(force["cycle"].to_numpy()) if "cycle" in force.columns else []
        if len(cycles) > 1:
            raise ValueError(
                f"the DataFrame holds {len(cycles)} cycles; the loop area is per cycle "
                "(select one, e.g. df[df.cycle == 3])"
            )
    x, y = columns(force, [current], ("force", "motor_current"))
    if x.size < 3:
        return float("nan")
    dx = np.roll(x, -1) - x
    ym = 0.5 * (y + np.roll(y, -1))
    return float(abs(np.einsum("i,i->", ym, dx)))


def smoothing_window(rate_hz: float, n: int | None = None) -> int:
    """The Savitzky-Golay window in samples: the odd number spanning SMOOTH_WINDOW_S at
    ``rate_hz`` (101 at 1 kHz), shrunk to fit a cycle of ``n`` samples."""
    half = max(2, round(0.5 * SMOOTH_WINDOW_S * rate_hz))
    w = 2 * half + 1
    if n is not None and w > n:
        w = n if n % 2 else n - 1
    return int(w)


@lru_cache(maxsize=16)
def _edge_operators(window: int) -> tuple[FloatArray, FloatArray]:
    """Matrices giving the derivative at the first and last window//2 samples of a quadratic
    fitted by least squares to the first / last ``window`` samples (scipy's ``mode="interp"``)."""
    h = window // 2
    t = np.arange(window, dtype=np.float64) - (window - 1) / 2.0
    V = np.vander(t, SMOOTH_POLYORDER + 1, increasing=True)  # 1, t, t^2
    P = np.linalg.pinv(V)  # (3, window): coefficients = P @ y
    left_t = t[:h]
    right_t = t[window - h :]
    left = P[1][None, :] + 2.0 * left_t[:, None] * P[2][None, :]
    right = P[1][None, :] + 2.0 * right_t[:, None] * P[2][None, :]
    return left, right


def savgol_derivative(y: ArrayLike, window: int) -> FloatArray:
    """First derivative (per sample) of the order-2 Savitzky-Golay smoothing of ``y``.

    Equals ``scipy.signal.savgol_filter(y, window, 2, deriv=1, mode="interp")``. Inside, the
    order-2 derivative kernel is the order-1 one, sum_k k y[i+k] / sum_k k^2 (the t^2 term is
    even), computed from cumulative sums in O(n); the edges fit a quadratic to the end windows."""
    v = as_array(y)
    n = v.size
    if window % 2 == 0 or window < SMOOTH_POLYORDER + 2:
        raise ValueError(f"window must be odd and >= {SMOOTH_POLYORDER + 2}, not {window}")
    if n < window:
        raise ValueError(f"{n} samples are fewer than the window ({window})")
    h = window // 2
    v0 = v - v.mean()  # smaller cumulative sums, better rounding
    j = np.arange(n, dtype=np.float64)
    c0 = np.concatenate([[0.0], np.cumsum(v0)])
    c1 = np.concatenate([[0.0], np.cumsum(j * v0)])
    # window sums for centres i = h .. n-h-1: c[i + h + 1] - c[i - h], as slices
    w0 = c0[2 * h + 1 :] - c0[: n - 2 * h]
    w1 = c1[2 * h + 1 :] - c1[: n - 2 * h]
    norm = h * (h + 1) * (2 * h + 1) / 3.0
    out = np.empty(n)
    out[h : n - h] = (w1 - j[h : n - h] * w0) / norm
    left, right = _edge_operators(window)
    out[:h] = left @ v0[:window]
    out[n - h :] = right @ v0[n - window :]
    return out


def segment_savgol_derivative(y: ArrayLike, starts: ArrayLike, window: int, *, scaled: bool = True) -> FloatArray:
    """:func:`savgol_derivative` of each segment (cycle) of ``y`` cut at ``starts``, for all
    segments at once. Inside, with C = cumsum(y) and D = cumsum(C) (Abel summation),
    sum_{k=-h..h} k y[i+k] = h (C[i+h] + C[i-h-1]) - (D[i+h-1] - D[i-h-1]); the segment edges
    are two batched matrix products. Segments shorter than ``window`` use the largest odd window
    that fits (0, "flat", below 4 samples). Agrees with the per-segment function to rounding
    (about 1e-10 relative). ``scaled=False`` skips the division by sum k^2 (sign only)."""
    v = as_array(y)
    n = v.size
    st = np.asarray(starts, dtype=np.intp)
    stops = np.append(st[1:], n).astype(np.intp)
    counts = stops - st
    out = np.zeros(n)
    if n == 0:
        return out
    h = window // 2
    norm = h * (h + 1) * (2 * h + 1) / 3.0
    v0 = v - v.mean()  # smaller cumulative sums, better rounding
    if n >= window:
        # C[m + 1] = sum of v0[:m + 1] and D[m + 1] = sum of C[:m + 2], shifted by one so that
        # index -1 of the formula is position 0 here
        C = np.empty(n + 1)
        C[0] = 0.0
        np.cumsum(v0, out=C[1:])
        D = np.cumsum(C)
        # centres i = h .. n-h-1: C[i+h] -> C[i+h+1], C[i-h-1] -> C[i-h], D likewise
        num = C[2 * h + 1 :] + C[: n - 2 * h]
        num *= h
        num -= D[2 * h : n]
        num += D[: n - 2 * h]
        if scaled:
            num /= norm
        out[h : n - h] = num  # wrong within h of a segment edge: those are overwritten here
        long = counts >= window
        if long.any():
            left, right = _edge_operators(window)
            if not scaled:
                left, right = left * norm, right * norm
            ar = np.arange(window)
            a = st[long][:, None]
            b = stops[long][:, None]
            out[a + ar[:h]] = np.einsum("sw,hw->sh", v0[a + ar], left)
            out[b - h + ar[:h]] = np.einsum("sw,hw->sh", v0[b - window + ar], right)
    for s0, e0 in zip(st[counts < window], stops[counts < window], strict=True):
        m = int(e0 - s0)
        w = m if m % 2 else m - 1  # the largest odd window that fits
        if w >= SMOOTH_POLYORDER + 2:
            d = savgol_derivative(v[s0:e0], w)
            out[s0:e0] = d if scaled else d * (w // 2) * (w // 2 + 1) * w / 3.0
    return out


def segment_branch_labels(force: ArrayLike, starts: ArrayLike, rate_hz: float = 1000.0) -> NDArray[np.int8]:
    """+1 where the smoothed force rises (loading), -1 where it falls (unloading), 0 where it is
    flat or the cycle is too short to smooth; cycle by cycle (cut at ``starts``)."""
    d = segment_savgol_derivative(force, starts, smoothing_window(rate_hz))
    return np.sign(d).astype(np.int8)


def branch_labels(force: ArrayLike, rate_hz: float = 1000.0) -> NDArray[np.int8]:
    """:func:`segment_branch_labels` of one cycle."""
    return segment_branch_labels(force, [0], rate_hz)


@dataclass(frozen=True)
class BranchBins:
    """Mean current of each branch in equal force bins (NaN where a branch has no sample);
    arrays are (cycles, bins) from :func:`segment_branch_bins`, (bins,) from
    :func:`branch_bins`."""

    edges: FloatArray  # bin edges (N): (cycles, n_bins + 1) or (n_bins + 1,)
    loading_a: FloatArray
    unloading_a: FloatArray

    @property
    def centers(self) -> FloatArray:
        return 0.5 * (self.edges[..., 1:] + self.edges[..., :-1])

    @property
    def used(self) -> NDArray[np.bool_]:
        """Bins where both branches have samples."""
        return np.isfinite(self.loading_a) & np.isfinite(self.unloading_a)


def segment_branch_bins(
    force: ArrayLike,
    current: ArrayLike,
    slope: ArrayLike,
    starts: ArrayLike,
    n_bins: int = N_BINS,
) -> BranchBins:
    """Per cycle (cut at ``starts``): bin ``force`` into ``n_bins`` equal bins between 10 % and
    90 % of that cycle's force range and average ``current`` per bin on each branch. ``slope``
    tells the branches apart by its sign (> 0 loading, < 0 unloading, 0 neither): branch labels
    or the smoothed force's derivative itself. One ``np.bincount`` for all cycles and bins."""
    f = as_array(force)
    i = as_array(current)
    d = np.asarray(slope)
    st = np.asarray(starts, dtype=np.intp)
    S = st.size
    counts = np.diff(np.append(st, f.size))
    fmin = np.minimum.reduceat(f, st)
    rng = np.maximum.reduceat(f, st) - fmin
    lo = fmin + BIN_LO * rng
    hi = fmin + BIN_HI * rng
    edges = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, n_bins + 1)[None, :]
    flat = ~(rng > 0)
    scale = n_bins / np.where(flat, 1.0, hi - lo)
    lo = np.where(flat, np.inf, lo)  # a flat cycle has no bins: every sample falls below
    u = f - np.repeat(lo, counts)
    u *= np.repeat(scale, counts)  # bin coordinate: 0 .. n_bins across 10-90 % of the range
    ok = u >= 0.0
    ok &= u <= n_bins
    ok &= d != 0
    np.clip(u, 0.0, n_bins - 0.5, out=u)  # the top edge belongs to the last bin; +-inf out
    # key = 2 (cycle * n_bins + bin) + (1 if unloading), everything else in one dump slot
    key = u.astype(np.intp)
    key += np.repeat(np.arange(0, S * n_bins, n_bins, dtype=np.intp), counts)
    key *= 2
    key += d < 0
    dump = 2 * n_bins * S
    key[~ok] = dump
    nb = np.bincount(key, minlength=dump + 1)[:dump].reshape(S, n_bins, 2)
    sums = np.bincount(key, weights=i, minlength=dump + 1)[:dump].reshape(S, n_bins, 2)
    means = np.full(nb.shape, np.nan)
    np.divide(sums, nb, out=means, where=nb > 0)
    return BranchBins(edges, means[:, :, 0], means[:, :, 1])


def branch_bins(force: ArrayLike, current: ArrayLike, labels: ArrayLike, n_bins: int = N_BINS) -> BranchBins:
    """:func:`segment_branch_bins` of one cycle (1-D arrays)."""
    b = segment_branch_bins(force, current, labels, [0], n_bins)
    return BranchBins(b.edges[0], b.loading_a[0], b.unloading_a[0])


def _numba_bins(
    f: FloatArray,
    i: FloatArray,
    st: NDArray[np.intp],
    stops: NDArray[np.intp],
    rate_hz: float,
    n_bins: int,
) -> tuple[FloatArray, BranchBins]:
    """Loop areas and branch bins from the compiled kernel (:mod:`._kernels`); cycles shorter
    than the smoothing window are redone with numpy."""
    from exo_cli.analysis._kernels import hysteresis_sums

    window = smoothing_window(rate_hz)
    left, right = _edge_operators(window)
    area, lohi, sums, nb = hysteresis_sums(f, i, st, stops, window, left, right, n_bins, BIN_LO, BIN_HI)
    counts = stops - st
    area[counts < 3] = np.nan
    means = np.full(nb.shape, np.nan)
    np.divide(sums, nb, out=means, where=nb > 0)
    lo, hi = lohi[:, 0], lohi[:, 1]
    edges = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, n_bins + 1)[None, :]
    bins = BranchBins(edges, means[:, :, 0], means[:, :, 1])
    for k in np.flatnonzero(counts < window):
        s0, e0 = int(st[k]), int(stops[k])
        slope = segment_savgol_derivative(f[s0:e0], [0], window, scaled=False)
        one = segment_branch_bins(f[s0:e0], i[s0:e0], slope, [0], n_bins)
        bins.loading_a[k] = one.loading_a[0]
        bins.unloading_a[k] = one.unloading_a[0]
    return area, bins


def segment_hysteresis(
    force: ArrayLike,
    current: ArrayLike,
    starts: ArrayLike,
    rate_hz: float = 1000.0,
    n_bins: int = N_BINS,
    *,
    engine: str = "numpy",
) -> list[dict[str, Any]]:
    """The per-cycle hysteresis blocks of metrics.md for consecutive cycles cut at ``starts``,
    vectorised over samples and cycles. ``engine="numba"``: the same numbers from a compiled
    loop (faster for many files; importing numba costs ~0.4 s)."""
    f = as_array(force)
    i = as_array(current)
    st = np.asarray(starts, dtype=np.intp)
    if st.size == 0:
        return []
    n = f.size
    stops = np.append(st[1:], n).astype(np.intp)
    counts = stops - st
    if engine == "numba":
        area, bins = _numba_bins(f, i, st, stops, rate_hz, n_bins)
        return _blocks(area, bins)
    if engine != "numpy":
        raise ValueError(f"engine must be 'numpy' or 'numba', not {engine!r}")
    # closed trapezoid line integral: each sample to the next (slices over all cycles; the
    # term from a cycle's last sample into the next cycle is swapped for the closing term back
    # to its own first sample)
    term = np.empty(n)
    term[-1] = 0.0
    np.add(i[:-1], i[1:], out=term[:-1])
    term[:-1] *= np.diff(f)
    last = stops - 1
    term[last] = (i[last] + i[st]) * (f[st] - f[last])
    area = 0.5 * np.abs(np.add.reduceat(term, st))
    area[counts < 3] = np.nan
    slope = segment_savgol_derivative(f, st, smoothing_window(rate_hz), scaled=False)
    return _blocks(area, segment_branch_bins(f, i, slope, st, n_bins))


def _blocks(area: FloatArray, bins: BranchBins) -> list[dict[str, Any]]:
    """Per-cycle blocks from the loop areas and the branch bins (both engines)."""
    used = bins.used
    n_used = used.sum(axis=1)
    load = np.where(used, bins.loading_a, 0.0)
    unload = np.where(used, bins.unloading_a, 0.0)
    denom = np.maximum(n_used, 1)
    loading_higher = load.sum(axis=1) >= unload.sum(axis=1)  # equal bin counts: compare sums
    diff = load - unload
    gap = np.where(used, np.abs(diff), -np.inf).max(axis=1)
    high = np.where(loading_higher[:, None], load, unload)
    low = np.where(loading_higher[:, None], unload, load)
    # metrics.md: a ratio of the branch means over the same bins (not a mean of bin ratios)
    high_mean = high.sum(axis=1) / denom
    low_mean = low.sum(axis=1) / denom
    load_mean = load.sum(axis=1) / denom
    unload_mean = unload.sum(axis=1) / denom
    mean_diff = diff.sum(axis=1) / denom
    out = []
    for k in range(area.size):
        has = bool(n_used[k])
        out.append(
            {
                "loop_area_an": num(area[k]),
                "max_branch_gap_a": num(gap[k]) if has else None,
                "branch_ratio": num(high_mean[k] / low_mean[k]) if has and low_mean[k] > 0 else None,
                "higher_branch": (LOADING if loading_higher[k] else UNLOADING) if has else None,
                "loading_minus_unloading_a": num(mean_diff[k]) if has else None,
                "loading_mean_a": num(load_mean[k]) if has else None,
                "unloading_mean_a": num(unload_mean[k]) if has else None,
                "bins_used": int(n_used[k]),
            }
        )
    return out


def cycle_hysteresis(
    force: ArrayLike, current: ArrayLike, rate_hz: float = 1000.0, n_bins: int = N_BINS
) -> dict[str, Any]:
    """The per-cycle hysteresis block of metrics.md for one cycle's samples."""
    return segment_hysteresis(force, current, [0], rate_hz, n_bins)[0]


def _mean_sd(values: list[float]) -> tuple[float | None, float | None]:
    arr = np.asarray(values, dtype=np.float64)
    if arr.size == 0:
        return None, None
    sd = float(np.std(arr, ddof=1)) if arr.size > 1 else float("nan")
    return num(np.mean(arr)), num(sd)


def aggregate_hysteresis(cycles: list[dict[str, Any]]) -> dict[str, Any]:
    """Per-file or pooled hysteresis from per-cycle blocks (metrics.md "Output"): mean and sample
    SD (ddof = 1) of the loop areas and of the per-cycle max gaps, the branch ratio of the pooled
    branch means over all cycles' bins (each cycle's bin means weighted by its bins used), and
    the branch that is higher in most cycles (a tie goes to the larger mean difference)."""
    areas = [c["loop_area_an"] for c in cycles if c.get("loop_area_an") is not None]
    gaps = [c["max_branch_gap_a"] for c in cycles if c.get("max_branch_gap_a") is not None]
    binned = [c for c in cycles if c.get("bins_used") and c.get("loading_mean_a") is not None]
    n_bins = sum(int(c["bins_used"]) for c in binned)
    load_pool = sum(c["loading_mean_a"] * c["bins_used"] for c in binned) / n_bins if n_bins else None
    unload_pool = sum(c["unloading_mean_a"] * c["bins_used"] for c in binned) / n_bins if n_bins else None
    diffs = [c["loading_minus_unloading_a"] for c in cycles if c.get("loading_minus_unloading_a") is not None]
    votes = Counter(c["higher_branch"] for c in cycles if c.get("higher_branch"))
    area_mean, area_sd = _mean_sd(areas)
    gap_mean, gap_sd = _mean_sd(gaps)
    ratio_pool: float | None = None
    if load_pool is not None and unload_pool is not None and min(load_pool, unload_pool) > 0:
        ratio_pool = num(max(load_pool, unload_pool) / min(load_pool, unload_pool))
    higher: str | None = None
    if votes:
        if votes[LOADING] != votes[UNLOADING]:
            higher = LOADING if votes[LOADING] > votes[UNLOADING] else UNLOADING
        else:
            higher = LOADING if float(np.mean(diffs)) >= 0 else UNLOADING
    return {
        "loop_area_an_mean": area_mean,
        "loop_area_an_sd": area_sd,
        "max_branch_gap_a": gap_mean,
        "branch_ratio": ratio_pool,
        "higher_branch": higher,
        "max_branch_gap_a_sd": gap_sd,
        "max_branch_gap_a_max": num(max(gaps)) if gaps else None,
        "higher_branch_cycles": {LOADING: votes[LOADING], UNLOADING: votes[UNLOADING]},
        "cycles": len(cycles),
    }


def hysteresis_metrics(
    force: Any,
    current: ArrayLike | None = None,
    cycle: ArrayLike | None = None,
    rate_hz: float | None = None,
) -> dict[str, Any]:
    """Hysteresis over several cycles: ``hysteresis_metrics(df)`` (complete cycles of a trial
    DataFrame, ``rate_hz`` from ``df.attrs``) or ``hysteresis_metrics(force, current, cycle,
    rate_hz)``. Returns the aggregate block plus ``per_cycle`` {cycle id: block}."""
    from exo_cli.analysis.cycles import cycle_spans, select_cycles

    if is_frame(force):
        from exo_cli.analysis._common import analysed_rows

        df = force[analysed_rows(force)]
        f = df["force"].to_numpy(dtype=np.float64)
        i = df["motor_current"].to_numpy(dtype=np.float64)
        c = df["cycle"].to_numpy()
        rate = float(rate_hz or force.attrs.get("rate_hz", 1000.0))
    else:
        if current is None or cycle is None:
            raise TypeError("hysteresis_metrics(force, current, cycle, rate_hz) or (df)")
        f, i, c = as_array(force), as_array(current), np.asarray(cycle)
        rate = float(rate_hz or 1000.0)
    index, ids, starts = select_cycles(c, cycle_spans(c).ids)
    blocks = segment_hysteresis(f[index], i[index], starts, rate)
    out = aggregate_hysteresis(blocks)
    out["per_cycle"] = {int(k): b for k, b in zip(ids, blocks, strict=True)}
    return out
