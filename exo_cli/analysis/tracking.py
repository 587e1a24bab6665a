"""Force-tracking error (design/metrics.md "Force tracking"; paper Fig. 13: 6.63 N RMS, 3.3 % of
the 200 N peak).

e = ``force`` - ``force_ref``; ``rmse_n`` = sqrt(mean(e^2)), ``mae_n`` = mean(|e|),
``max_abs_error_n`` = max(|e|), ``bias_n`` = mean(e), ``peak_ref_n`` = max(``force_ref``),
``rmse_pct_peak`` = 100 ``rmse_n`` / ``peak_ref_n``; where the file has ``force_ref_law`` (F_r of
the virtual impedance law itself, eq. 14, before the minimum tension), ``rmse_law_n`` = the same RMS
against it, so the error the minimum tension adds on purpose near upright shows.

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

from exo_cli.analysis._common import FloatArray, columns, is_frame, num

TRACKING_KEYS = ("rmse_n", "mae_n", "max_abs_error_n", "bias_n", "peak_ref_n", "rmse_pct_peak", "rmse_law_n")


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


def rmse_law_n(force: Any, force_ref_law: ArrayLike | None = None) -> float:
    """RMS of force - ``force_ref_law`` in N (metrics.md): the error against the impedance law
    itself, before the minimum tension (eq. 14)."""
    f, r = columns(force, [force_ref_law], ("force", "force_ref_law"))
    e = f - r
    return float(np.sqrt(np.mean(e * e)))


def tracking_metrics(
    force: Any, force_ref: ArrayLike | None = None, force_ref_law: ArrayLike | None = None
) -> dict[str, float | None]:
    """The tracking numbers of metrics.md as a dict (JSON-safe: NaN becomes None);
    ``rmse_law_n`` when ``force_ref_law`` is given (or is a column of the DataFrame)."""
    if is_frame(force) and "force_ref_law" in force.columns:
        f, r, law = columns(force, [None, None], ("force", "force_ref", "force_ref_law"))
        return TrackingSums.from_arrays(f, r, law).metrics()
    if force_ref_law is not None:
        f, r, law = columns(force, [force_ref, force_ref_law], ("force", "force_ref", "force_ref_law"))
        return TrackingSums.from_arrays(f, r, law).metrics()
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
    #: samples that have ``force_ref_law``, and the sum of (force - force_ref_law)^2 over them
    law_n: int = 0
    sum_law_e2: float = 0.0

    @classmethod
    def from_arrays(
        cls, force: FloatArray, force_ref: FloatArray, force_ref_law: FloatArray | None = None
    ) -> TrackingSums:
        e = force - force_ref
        if e.size == 0:
            return cls()
        a = np.abs(e)
        law_n, law_e2 = 0, 0.0
        if force_ref_law is not None:
            el = force - force_ref_law
            law_n, law_e2 = int(el.size), float(np.einsum("i,i->", el, el))
        return cls(
            n=int(e.size),
            sum_e=float(np.sum(e)),
            sum_e2=float(np.einsum("i,i->", e, e)),
            sum_abs=float(np.sum(a)),
            max_abs=float(np.max(a)),
            peak_ref=float(np.max(force_ref)),
            law_n=law_n,
            sum_law_e2=law_e2,
        )

    def __add__(self, other: TrackingSums) -> TrackingSums:
        return TrackingSums(
            n=self.n + other.n,
            sum_e=self.sum_e + other.sum_e,
            sum_e2=self.sum_e2 + other.sum_e2,
            sum_abs=self.sum_abs + other.sum_abs,
            max_abs=float(np.fmax(self.max_abs, other.max_abs)),
            peak_ref=float(np.fmax(self.peak_ref, other.peak_ref)),
            law_n=self.law_n + other.law_n,
            sum_law_e2=self.sum_law_e2 + other.sum_law_e2,
        )

    def metrics(self) -> dict[str, float | None]:
        """The metrics.md tracking numbers (None when there are no samples). ``rmse_law_n`` only
        when every sample has ``force_ref_law``: each figure is over the same samples."""
        if self.n == 0:
            return dict.fromkeys(TRACKING_KEYS)
        rmse = np.sqrt(self.sum_e2 / self.n)
        pct = 100.0 * rmse / self.peak_ref if self.peak_ref != 0 else float("nan")
        law = np.sqrt(self.sum_law_e2 / self.n) if self.law_n == self.n else None
        return {
            "rmse_n": num(rmse),
            "mae_n": num(self.sum_abs / self.n),
            "max_abs_error_n": num(self.max_abs),
            "bias_n": num(self.sum_e / self.n),
            "peak_ref_n": num(self.peak_ref),
            "rmse_pct_peak": num(pct),
            "rmse_law_n": num(law),
        }


def law_sums(force: FloatArray, force_ref_law: FloatArray | None, starts: NDArray[np.intp]) -> list[tuple[int, float]]:
    """Per segment: (samples with the law, sum of (force - force_ref_law)^2); zeros without it."""
    if force_ref_law is None or starts.size == 0:
        return [(0, 0.0)] * int(starts.size)
    el = force - force_ref_law
    counts = np.diff(np.append(starts, el.size))
    s2 = np.add.reduceat(el * el, starts)
    return [(int(c), float(v)) for c, v in zip(counts, s2, strict=True)]


def segment_tracking(
    force: FloatArray, force_ref: FloatArray, starts: NDArray[np.intp], force_ref_law: FloatArray | None = None
) -> list[TrackingSums]:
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
    law = law_sums(force, force_ref_law, starts)
    return [
        TrackingSums(int(c), float(se), float(se2), float(sa), float(ma), float(p), ln, le2)
        for c, se, se2, sa, ma, p, (ln, le2) in zip(counts, s_e, s_e2, s_a, m_a, peak, law, strict=True)
    ]
