"""Force-tracking error (design/metrics.md "Force tracking"; paper Fig. 13: 6.63 N RMS, 3.3 % of
the 200 N peak).

e = ``force`` - ``force_ref``; ``rmse_n`` = sqrt(mean(e^2)), ``mae_n`` = mean(|e|),
``max_abs_error_n`` = max(|e|), ``bias_n`` = mean(e), ``peak_ref_n`` = max(``force_ref``),
``rmse_pct_peak`` = 100 ``rmse_n`` / ``peak_ref_n``.

Each function takes ``(force, force_ref)`` arrays, or one trial DataFrame (then its analysed rows:
samples inside complete cycles). :class:`TrackingSums` holds running sums so that per-cycle,
per-file and pooled values come from one pass over the samples (pooling = adding sums, which is
the same as computing over the concatenated samples).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from exo_cli.analysis._common import FloatArray, columns, num

TRACKING_KEYS = ("rmse_n", "mae_n", "max_abs_error_n", "bias_n", "peak_ref_n", "rmse_pct_peak")


def tracking_error(force: Any, force_ref: ArrayLike | None = None) -> FloatArray:
    """e = force - force_ref, sample by sample (N)."""
    f, r = columns(force, [force_ref], ("force", "force_ref"))
    return f - r


def rmse_n(force: Any, force_ref: ArrayLike | None = None) -> float:
    """Root-mean-square tracking error sqrt(mean(e^2)) in N (metrics.md; paper: 6.63 N)."""
    e = tracking_error(force, force_ref)
    return float(np.sqrt(np.mean(e * e)))


def mae_n(force: Any, force_ref: ArrayLike | None = None) -> float:
    """Mean absolute tracking error mean(|e|) in N (metrics.md)."""
    return float(np.mean(np.abs(tracking_error(force, force_ref))))


def max_abs_error_n(force: Any, force_ref: ArrayLike | None = None) -> float:
    """Largest absolute tracking error max(|e|) in N (metrics.md)."""
    return float(np.max(np.abs(tracking_error(force, force_ref))))


def bias_n(force: Any, force_ref: ArrayLike | None = None) -> float:
    """Mean signed tracking error mean(e) in N: > 0 when the cable pulls harder than asked."""
    return float(np.mean(tracking_error(force, force_ref)))


def peak_ref_n(force_ref: Any) -> float:
    """Peak of the force reference max(force_ref) in N (metrics.md; paper: 200 N)."""
    if hasattr(force_ref, "columns"):
        (r,) = columns(force_ref, [], ("force_ref",))
    else:
        r = np.asarray(force_ref, dtype=np.float64)
    return float(np.max(r))


def rmse_pct_peak(force: Any, force_ref: ArrayLike | None = None) -> float:
    """RMSE as a percentage of the reference's peak, 100 rmse_n / peak_ref_n (paper: 3.3 %)."""
    f, r = columns(force, [force_ref], ("force", "force_ref"))
    return 100.0 * rmse_n(f, r) / peak_ref_n(r)


def tracking_metrics(force: Any, force_ref: ArrayLike | None = None) -> dict[str, float | None]:
    """All six tracking numbers of metrics.md as a dict (JSON-safe: NaN becomes None)."""
    f, r = columns(force, [force_ref], ("force", "force_ref"))
    return TrackingSums.from_arrays(f, r).metrics()


@dataclass
class TrackingSums:
    """Sufficient statistics of the tracking error over a set of samples."""

    n: int = 0
    sum_e: float = 0.0
    sum_e2: float = 0.0
    sum_abs: float = 0.0
    max_abs: float = float("nan")
    peak_ref: float = float("nan")

    @classmethod
    def from_arrays(cls, force: FloatArray, force_ref: FloatArray) -> TrackingSums:
        e = force - force_ref
        if e.size == 0:
            return cls()
        a = np.abs(e)
        return cls(
            n=int(e.size),
            sum_e=float(np.sum(e)),
            sum_e2=float(np.einsum("i,i->", e, e)),
            sum_abs=float(np.sum(a)),
            max_abs=float(np.max(a)),
            peak_ref=float(np.max(force_ref)),
        )

    def __add__(self, other: TrackingSums) -> TrackingSums:
        return TrackingSums(
            n=self.n + other.n,
            sum_e=self.sum_e + other.sum_e,
            sum_e2=self.sum_e2 + other.sum_e2,
            sum_abs=self.sum_abs + other.sum_abs,
            max_abs=float(np.fmax(self.max_abs, other.max_abs)),
            peak_ref=float(np.fmax(self.peak_ref, other.peak_ref)),
        )

    def metrics(self) -> dict[str, float | None]:
        """The six metrics.md tracking numbers (None when there are no samples)."""
        if self.n == 0:
            return dict.fromkeys(TRACKING_KEYS)
        rmse = np.sqrt(self.sum_e2 / self.n)
        pct = 100.0 * rmse / self.peak_ref if self.peak_ref != 0 else float("nan")
        return {
            "rmse_n": num(rmse),
            "mae_n": num(self.sum_abs / self.n),
            "max_abs_error_n": num(self.max_abs),
            "bias_n": num(self.sum_e / self.n),
            "peak_ref_n": num(self.peak_ref),
            "rmse_pct_peak": num(pct),
        }


def segment_tracking(force: FloatArray, force_ref: FloatArray, starts: NDArray[np.intp]) -> list[TrackingSums]:
    """Tracking sums of consecutive segments (cycles) of the samples, vectorised with
    ``np.add.reduceat``; ``starts`` are the first index of each (non-empty) segment."""
    if starts.size == 0:
        return []
    e = force - force_ref
    counts = np.diff(np.append(starts, e.size))
    s_e = np.add.reduceat(e, starts)
    tmp = np.abs(e)
    s_a = np.add.reduceat(tmp, starts)
    m_a = np.maximum.reduceat(tmp, starts)
    np.multiply(e, e, out=tmp)
    s_e2 = np.add.reduceat(tmp, starts)
    peak = np.maximum.reduceat(force_ref, starts)
    return [
        TrackingSums(int(c), float(se), float(se2), float(sa), float(ma), float(p))
        for c, se, se2, sa, ma, p in zip(counts, s_e, s_e2, s_a, m_a, peak, strict=True)
    ]
