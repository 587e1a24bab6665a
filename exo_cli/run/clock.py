"""Clocks for the control loop.

The simulated plant needs none (:class:`SimClock` returns at once). On the rig,
:class:`RealTimeClock` paces ticks against absolute deadlines t0 + k dt (never relative to the
previous tick, which drifts), sleeping until shortly before the deadline and spinning only for
the rest (``design/engineering-notes.md``: a short spin leaves the interpreter lock to the IMU
and CAN threads).
"""

from __future__ import annotations

import time


class SimClock:
    """Simulated time: every tick is due at once."""

    realtime = False

    def start(self) -> None:
        pass

    def wait(self, k: int) -> float:
        """Return the lateness of tick ``k`` (always 0)."""
        return 0.0

    def now_s(self) -> float:
        return 0.0


class RealTimeClock:
    """Absolute deadlines, sleep then spin."""

    realtime = True

    def __init__(self, rate_hz: float, spin_s: float = 0.0003) -> None:
        self.period_ns = int(round(1e9 / rate_hz))
        self.spin_ns = int(spin_s * 1e9)
        self.t0_ns = 0

    def start(self) -> None:
        self.t0_ns = time.perf_counter_ns()

    def now_s(self) -> float:
        return (time.perf_counter_ns() - self.t0_ns) * 1e-9

    def wait(self, k: int) -> float:
        """Block until tick ``k``'s deadline; return how late it started (s)."""
        deadline = self.t0_ns + k * self.period_ns
        now = time.perf_counter_ns()
        remaining = deadline - now - self.spin_ns
        if remaining > 0:
            time.sleep(remaining * 1e-9)
        while True:
            now = time.perf_counter_ns()
            if now >= deadline:
                return (now - deadline) * 1e-9
