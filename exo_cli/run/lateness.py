"""Tick lateness of a real-time run in bounded memory, with the exact percentiles of the whole run.

The loop used to keep every tick's lateness (8 bytes a tick: 690 MB a day) to take its median
and percentiles at the end. The clock measures lateness in whole nanoseconds
(:class:`~exo_cli.run.clock.RealTimeClock`), so a histogram of 1 ns bins below 1 ms holds the
same information exactly; the rarer ticks 1 ms or more late are kept one by one (up to
:data:`SLOW_KEPT`; beyond that, in 10 us bins, and the percentiles that fall there are known to
10 us). :meth:`LatenessStats.summary` gives what ``numpy.percentile`` gives on the whole array
(linear interpolation between order statistics).
"""

from __future__ import annotations

import numpy as np

FINE_NS = 1_000_000  #: ticks later than this (1 ms) are kept one by one
SLOW_KEPT = 200_000
COARSE_BIN_NS = 10_000
COARSE_BINS = 100_000  #: up to 1 s; later still counts in the last bin (max stays exact)


class LatenessStats:
    """Add one tick's lateness (s) per tick; :meth:`summary` at the end. No allocation per tick."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.fine = np.zeros(FINE_NS, dtype=np.uint32)  # 4 MB; 49 days of ticks per bin at 1 kHz
        self.slow = np.empty(SLOW_KEPT)
        self.n_slow = 0
        self.coarse = np.zeros(COARSE_BINS, dtype=np.int64)
        self.n_coarse = 0
        self.ticks = 0
        self.max_s = 0.0
        self.late_ticks = 0

    def add(self, late_s: float) -> None:
        ns = int(round(late_s * 1e9))
        self.ticks += 1
        if late_s > self.max_s:
            self.max_s = late_s
        if late_s > self.period_s:
            self.late_ticks += 1
        if ns < FINE_NS:
            self.fine[ns if ns > 0 else 0] += 1
        elif self.n_slow < SLOW_KEPT:
            self.slow[self.n_slow] = late_s
            self.n_slow += 1
        else:
            self.coarse[min((ns - FINE_NS) // COARSE_BIN_NS, COARSE_BINS - 1)] += 1
            self.n_coarse += 1

    def _order_stat(self, i: int, cum: np.ndarray, slow_sorted: np.ndarray) -> float:
        """The ``i``-th smallest lateness (s), counting from 0."""
        n_fine = int(cum[-1])
        if i < n_fine:
            return float(np.searchsorted(cum, i, side="right")) * 1e-9
        i -= n_fine
        if i < slow_sorted.size:
            return float(slow_sorted[i])
        i -= slow_sorted.size
        # the coarse bins start where the kept slow ticks may also lie: approximate, to 10 us
        ccum = np.cumsum(self.coarse)
        b = int(np.searchsorted(ccum, i, side="right"))
        return min((FINE_NS + (b + 0.5) * COARSE_BIN_NS) * 1e-9, self.max_s)

    def percentile(self, q: float) -> float:
        cum = np.cumsum(self.fine, dtype=np.int64)
        slow_sorted = np.sort(self.slow[: self.n_slow])
        rank = (self.ticks - 1) * q / 100.0
        lo = int(np.floor(rank))
        hi = min(lo + 1, self.ticks - 1)
        a = self._order_stat(lo, cum, slow_sorted)
        b = self._order_stat(hi, cum, slow_sorted) if hi != lo else a
        return a + (b - a) * (rank - lo)

    def summary(self) -> dict[str, float]:
        """Median, p99, p99.9 and max lateness, and how many ticks were later than one period
        (the ``/timing`` group's summary attributes, design/trial-format.md)."""
        return {
            "lateness_median_s": self.percentile(50.0),
            "lateness_p99_s": self.percentile(99.0),
            "lateness_p999_s": self.percentile(99.9),
            "lateness_max_s": float(self.max_s),
            "late_ticks": int(self.late_ticks),
            "ticks": int(self.ticks),
        }
