"""Compiled (numba) hysteresis for many files: the same numbers as the numpy implementation in
:mod:`.hysteresis` (tested equal), in one fused loop per cycle instead of ~30 passes of numpy over
the whole trial. Measured on 83 000-sample trials: 2.1-3.3 ms per file with numpy, ~0.3 ms here.

Importing numba costs ~0.4 s, so :func:`exo_cli.analysis.analyze_files` uses this only for
batches (``NUMBA_MIN_FILES``); cycles shorter than the smoothing window go through numpy.
"""

from __future__ import annotations

from typing import Any

import numba as nb
import numpy as np

from exo_cli.analysis._common import FloatArray


@nb.njit(cache=True)
def _hysteresis_sums(
    f: Any,
    i: Any,
    starts: Any,
    stops: Any,
    window: int,
    left: Any,
    right: Any,
    n_bins: int,
    lo_frac: float,
    hi_frac: float,
) -> tuple[Any, Any, Any, Any]:  # pragma: no cover - compiled
    """Per cycle: closed trapezoid loop area, the bin edges, and per (bin, branch) current sums
    and counts; branches from the sign of the order-2 Savitzky-Golay slope (running sums inside
    the cycle, quadratic end fits at its edges)."""
    S = starts.size
    area = np.empty(S)
    edges_lo = np.empty(S)
    edges_hi = np.empty(S)
    sums = np.zeros((S, n_bins, 2))
    counts = np.zeros((S, n_bins, 2))
    h = window // 2
    slope = np.empty((stops - starts).max() if S else 0)
    for s in range(S):
        a = starts[s]
        b = stops[s]
        n = b - a
        acc = 0.0
        fmin = f[a]
        fmax = f[a]
        mean = 0.0
        for k in range(a, b):
            fk = f[k]
            mean += fk
            if fk < fmin:
                fmin = fk
            if fk > fmax:
                fmax = fk
            if k + 1 < b:
                acc += (i[k] + i[k + 1]) * (f[k + 1] - fk)
        acc += (i[b - 1] + i[a]) * (f[a] - f[b - 1])
        area[s] = 0.5 * abs(acc)
        mean /= n
        rng = fmax - fmin
        lo = fmin + lo_frac * rng
        hi = fmin + hi_frac * rng
        edges_lo[s] = lo
        edges_hi[s] = hi
        if n < window or not rng > 0:
            continue
        # slope numerator (sum_k k v[j+k]) of the centred v = f - mean, per sample of the cycle
        for j in range(h):
            nl = 0.0
            nr = 0.0
            for m in range(window):
                nl += left[j, m] * (f[a + m] - mean)
                nr += right[j, m] * (f[b - window + m] - mean)
            slope[j] = nl
            slope[n - h + j] = nr
        w0 = 0.0
        num = 0.0
        for k in range(-h, h + 1):
            v = f[a + h + k] - mean
            w0 += v
            num += k * v
        slope[h] = num
        for j in range(h, n - h - 1):
            v_out = f[a + j - h] - mean
            v_in = f[a + j + h + 1] - mean
            w0 += v_in - v_out
            num += h * v_out + (h + 1) * v_in - w0
            slope[j + 1] = num
        scale = n_bins / (hi - lo)
        for j in range(n):
            d = slope[j]
            u = (f[a + j] - lo) * scale  # as the numpy code computes it, to bin identically
            if d == 0.0 or not (u >= 0.0 and u <= n_bins):
                continue
            kb = int(min(u, n_bins - 0.5))
            br = 0 if d > 0.0 else 1
            sums[s, kb, br] += i[a + j]
            counts[s, kb, br] += 1.0
    return area, np.stack((edges_lo, edges_hi), axis=1), sums, counts


def hysteresis_sums(
    force: FloatArray,
    current: FloatArray,
    starts: Any,
    stops: Any,
    window: int,
    left: FloatArray,
    right: FloatArray,
    n_bins: int,
    lo_frac: float,
    hi_frac: float,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Typed entry to the compiled kernel (see :func:`_hysteresis_sums`)."""
    out = _hysteresis_sums(
        np.ascontiguousarray(force, dtype=np.float64),
        np.ascontiguousarray(current, dtype=np.float64),
        np.asarray(starts, dtype=np.int64),
        np.asarray(stops, dtype=np.int64),
        int(window),
        left,
        right,
        int(n_bins),
        float(lo_frac),
        float(hi_frac),
    )
    return out  # type: ignore[no-any-return]


@nb.njit(cache=True)
def _tracking_moments(
    f: Any, r: Any, x: Any, starts: Any, stops: Any, x0: float, f0: float, r0: float
) -> tuple[Any, Any]:  # pragma: no cover - compiled
    """Per cycle: n, sum e, sum e^2, sum |e|, max |e|, max force_ref (e = f - r); over all
    samples, of x - x0, f - f0, r - r0 (shifted near their means, so that the centred moments
    lose no digits): sums of x, x^2, f, f^2, x f, r, r^2, x r."""
    S = starts.size
    cyc = np.zeros((S, 6))
    tot = np.zeros(8)
    for s in range(S):
        se = 0.0
        se2 = 0.0
        sa = 0.0
        ma = 0.0
        pk = -np.inf
        for k in range(starts[s], stops[s]):
            e = f[k] - r[k]
            a = abs(e)
            se += e
            se2 += e * e
            sa += a
            if a > ma:
                ma = a
            if r[k] > pk:
                pk = r[k]
            xk = x[k] - x0
            fk = f[k] - f0
            rk = r[k] - r0
            tot[0] += xk
            tot[1] += xk * xk
            tot[2] += fk
            tot[3] += fk * fk
            tot[4] += xk * fk
            tot[5] += rk
            tot[6] += rk * rk
            tot[7] += xk * rk
        cyc[s, 0] = stops[s] - starts[s]
        cyc[s, 1] = se
        cyc[s, 2] = se2
        cyc[s, 3] = sa
        cyc[s, 4] = ma
        cyc[s, 5] = pk
    return cyc, tot


def tracking_moments(
    force: FloatArray,
    force_ref: FloatArray,
    x: FloatArray,
    starts: Any,
    stops: Any,
    shifts: tuple[float, float, float],
) -> tuple[FloatArray, FloatArray]:
    """Typed entry to :func:`_tracking_moments`; ``shifts`` = (x0, f0, r0)."""
    out = _tracking_moments(
        np.ascontiguousarray(force, dtype=np.float64),
        np.ascontiguousarray(force_ref, dtype=np.float64),
        np.ascontiguousarray(x, dtype=np.float64),
        np.asarray(starts, dtype=np.int64),
        np.asarray(stops, dtype=np.int64),
        *map(float, shifts),
    )
    return out  # type: ignore[no-any-return]
