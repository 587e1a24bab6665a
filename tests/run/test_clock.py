"""exo_cli.run.clock: every clock calls the plant's prefetch once per tick before the tick starts
(the real-time clock as it wakes, before its spin) and records how long it took. No timing
asserted beyond lower bounds that a slow machine only makes larger."""

from __future__ import annotations

import time

import pytest

from exo_cli.run.clock import PacedSimClock, RealTimeClock, SimClock


@pytest.mark.parametrize("make", [SimClock, lambda: PacedSimClock(1000.0), lambda: RealTimeClock(1000.0)])
def test_early_is_called_once_per_tick_before_wait_returns(make) -> None:
    clock = make()
    calls: list[int] = []
    clock.start()
    for k in range(5):
        clock.wait(k, lambda k=k: calls.append(k))
        assert calls == list(range(k + 1))  # before the tick, once
    clock.wait(5)  # without one: nothing called, nothing fails
    assert calls == list(range(5))


def test_the_realtime_clock_calls_early_before_the_deadline_when_there_is_slack() -> None:
    clock = RealTimeClock(100.0, spin_s=0.003)  # 10 ms ticks, 3 ms of spin
    clock.start()
    seen: list[int] = []

    def early() -> None:
        seen.append(time.perf_counter_ns())
        time.sleep(0.001)

    for k in range(1, 4):
        late = clock.wait(k, early)
        deadline = clock.t0_ns + k * clock.period_ns
        assert time.perf_counter_ns() >= deadline and late >= 0.0  # the tick never starts early
        assert clock.early_s >= 0.001  # how long the call took, recorded (at least its sleep)
    # the calls came before their deadlines unless the machine stalled for the whole slack
    # (7 ms of sleep, then the call): at least one of three did
    assert any(t < clock.t0_ns + (k + 1) * clock.period_ns for k, t in enumerate(seen))


def test_an_early_call_that_overruns_the_deadline_makes_the_tick_late() -> None:
    clock = RealTimeClock(1000.0, spin_s=0.0003)
    clock.start()
    late = clock.wait(1, lambda: time.sleep(0.005))  # 5 ms of receiving in a 1 ms tick
    assert late >= 0.004 and clock.early_s >= 0.005
