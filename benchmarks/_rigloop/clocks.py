"""The clocks the loop runs on in the benchmark: the production RealTimeClock remembering its
start, and the naive ``time.sleep(dt)`` baseline."""

from __future__ import annotations

import time
from typing import Any, ClassVar


def recording_clock() -> type:
    """The production RealTimeClock, remembering its t0 (to place ticks on the probe's clock)."""
    from exo_cli.run.clock import RealTimeClock

    class RecordingClock(RealTimeClock):
        started: ClassVar[list[float]] = []

        def start(self) -> None:
            super().start()
            RecordingClock.started.append(self.t0_ns * 1e-9)

    return RecordingClock


class NaiveSleepClock:
    """The naive loop: ``time.sleep(dt)`` after each tick, no deadline; lateness still measured
    against the absolute deadlines t0 + k dt."""

    realtime = True
    started: ClassVar[list[float]] = []

    early_s = 0.0  #: the plant's prefetch runs in the tick here (a naive loop has no slack)

    def __init__(self, rate_hz: float, spin_s: float = 0.0) -> None:
        self.dt = 1.0 / rate_hz
        self.t0 = 0.0

    def start(self) -> None:
        self.t0 = time.perf_counter()
        NaiveSleepClock.started.append(self.t0)

    def now_s(self) -> float:
        return time.perf_counter() - self.t0

    def wait(self, k: int, early: Any = None) -> float:
        if k:
            time.sleep(self.dt)
        if early is not None:
            early()
        return max(0.0, time.perf_counter() - (self.t0 + k * self.dt))
