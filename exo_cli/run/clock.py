"""Clocks for the control loop.

The simulated plant needs none (:class:`SimClock` returns at once); with ``--realtime``
:class:`PacedSimClock` holds it to 1x (sleeping only: a simulation has no deadline to spin
for), so that the live view and the LSL stream can be tried without hardware. On the rig,
:class:`RealTimeClock` paces ticks against absolute deadlines t0 + k dt (never relative to the
previous tick, which drifts), sleeping until shortly before the deadline and spinning only for
the rest (``design/engineering-notes.md``: a short spin leaves the interpreter lock to the IMU
and CAN threads).

``wait(k, early)`` calls ``early`` once per tick before it returns: the real-time clock calls it
as it wakes, before the spin, so that the plant receives its inputs (the rig: the drive's reply to
the last command, the IMU's frames; ``Plant.prefetch``) in the slack before the deadline, and the
tick proper starts with them decoded. The replies have long arrived by then (a drive answers
within a fraction of a millisecond of the command, rig-interface.md), so the tick sees the same
data, and sends its command sooner after its deadline. :attr:`RealTimeClock.early_s` is how long
the last call took (the trial file's ``/timing/prefetch``); a call that runs past the deadline
makes the tick late, and the lateness says so.

Every clock tells the functions in :attr:`on_start` when the trial's time 0 was, on
``time.perf_counter_ns`` (CLOCK_MONOTONIC on Linux, the same in every process): the writer's side
maps trial time onto the LSL clock from it (:mod:`exo_cli.stream.clock`). ``wall_time`` says
whether trial time then follows the wall clock (the simulated plant unpaced runs faster).
"""

from __future__ import annotations

import time
from collections.abc import Callable

StartFn = Callable[[int], None]  #: called with the trial's time 0 on time.perf_counter_ns
EarlyFn = Callable[[], object]  #: called once per tick before the deadline (Plant.prefetch)


class SimClock:
    """Simulated time: every tick is due at once."""

    realtime = False
    wall_time = False
    early_s = 0.0  #: simulated time: an early call costs no tick anything

    def __init__(self) -> None:
        self.on_start: list[StartFn] = []
        self.t0_ns = 0

    def start(self) -> None:
        self.t0_ns = time.perf_counter_ns()
        for fn in self.on_start:
            fn(self.t0_ns)

    def wait(self, k: int, early: EarlyFn | None = None) -> float:
        """Call ``early``; return the lateness of tick ``k`` (always 0)."""
        if early is not None:
            early()
        return 0.0

    def now_s(self) -> float:
        return 0.0


class PacedSimClock(SimClock):
    """The simulated plant at 1x: tick ``k`` waits for t0 + k dt by sleeping (no spin: a late
    simulated tick harms nobody, and the loop catches up). The loop still treats it as
    simulated time (``realtime`` False): the rows are stamped k dt and the file is the same as
    an unpaced run's with the same seed."""

    wall_time = True

    def __init__(self, rate_hz: float) -> None:
        super().__init__()
        self.period_ns = int(round(1e9 / rate_hz))

    def wait(self, k: int, early: EarlyFn | None = None) -> float:
        remaining = self.t0_ns + k * self.period_ns - time.perf_counter_ns()
        if remaining > 0:
            time.sleep(remaining * 1e-9)
        if early is not None:
            early()
        return -remaining * 1e-9 if remaining < 0 else 0.0


class RealTimeClock:
    """Absolute deadlines, sleep then spin."""

    realtime = True
    wall_time = True

    def __init__(self, rate_hz: float, spin_s: float = 0.0003) -> None:
        self.period_ns = int(round(1e9 / rate_hz))
        self.spin_ns = int(spin_s * 1e9)
        self.t0_ns = 0
        self.on_start: list[StartFn] = []
        #: how long the last tick's ``early`` call took (s); 0 without one
        self.early_s = 0.0

    def start(self) -> None:
        self.t0_ns = time.perf_counter_ns()
        for fn in self.on_start:
            fn(self.t0_ns)

    def now_s(self) -> float:
        return (time.perf_counter_ns() - self.t0_ns) * 1e-9

    def wait(self, k: int, early: EarlyFn | None = None) -> float:
        """Block until tick ``k``'s deadline, calling ``early`` on waking (before the spin);
        return how late the tick started (s)."""
        deadline = self.t0_ns + k * self.period_ns
        now = time.perf_counter_ns()
        remaining = deadline - now - self.spin_ns
        if remaining > 0:
            time.sleep(remaining * 1e-9)
        if early is not None:
            t = time.perf_counter_ns()
            early()
            self.early_s = (time.perf_counter_ns() - t) * 1e-9
        while True:
            now = time.perf_counter_ns()
            if now >= deadline:
                return (now - deadline) * 1e-9
