"""The protocol clock: which cycle and phase every tick belongs to, and the standing rests between
blocks of cycles, in constant memory.

The loop asks for one tick at a time (:func:`cue_at`, :func:`rest_at`), so an hour or a day of
cycles costs no more memory than ten (a table of every tick was 13 bytes per tick: 47 MB for an
hour). :func:`cue_schedule` gives the same values for a range of ticks, for analysis and tests;
:func:`cue_list` is what the subject is told and when; :class:`CueSpeaker` tells it, from a thread of
its own, on a real-time run (the rig).

Timeline (``TimingConfig``): the lead-in (tare, ramp-in), then blocks of ``block_cycles``
cycles, a rest of ``rest_s`` after every block but the last, the lead-out. The cycle index
counts on across blocks; outside cycles (lead-in, rests, lead-out) cycle and phase are -1.
"""

from __future__ import annotations

import contextlib
import math
import sys
import threading
from collections.abc import Callable

import numba as nb
import numpy as np

from exo_cli.protocol.schema import TimingConfig

# clock columns
C_RATE, C_LEAD_IN, C_CYCLE_S, C_FLEXION_S, C_CYCLES, C_BLOCK, C_REST_S, C_N_RESTS, N_CLOCK = range(9)


def clock_params(timing: TimingConfig) -> np.ndarray:
    """The protocol clock as the compiled :func:`cue_at` and :func:`rest_at` take it."""
    clock = np.zeros(N_CLOCK)
    clock[C_RATE] = timing.rate_hz
    clock[C_LEAD_IN] = timing.lead_in_s
    clock[C_CYCLE_S] = timing.cycle_s
    clock[C_FLEXION_S] = timing.flexion_s
    clock[C_CYCLES] = float(timing.cycles)
    clock[C_BLOCK] = float(timing.block_cycles) if timing.has_rests else 0.0
    clock[C_REST_S] = timing.rest_s if timing.has_rests else 0.0
    clock[C_N_RESTS] = float(timing.n_rests)
    return clock


@nb.njit(cache=True, inline="always")
def _place(t: float, clock: np.ndarray) -> tuple[int, int, int, float]:
    """(cycle, phase, rest, seconds into the rest) at ``t`` s after the lead-in."""
    cycle_s, flexion_s, cycles = clock[C_CYCLE_S], clock[C_FLEXION_S], clock[C_CYCLES]
    block, rest_s = clock[C_BLOCK], clock[C_REST_S]
    if t < 0.0:
        return -1, -1, -1, 0.0
    first = 0.0
    if block > 0.0:
        block_s = block * cycle_s + rest_s
        # the block this time falls in (after the last block there are no more rests)
        j = min(float(math.floor(t / block_s)), clock[C_N_RESTS])
        w = t - j * block_s
        if j < clock[C_N_RESTS] and w >= block * cycle_s:
            return -1, -1, int(j), w - block * cycle_s
        first = j * block
        t = w
    c = math.floor(t / cycle_s)
    if first + c >= cycles:
        return -1, -1, -1, 0.0
    within = t - c * cycle_s
    return int(first + c), 0 if within < flexion_s else 1, -1, 0.0


@nb.njit(cache=True)
def cue_at(k: int, clock: np.ndarray) -> tuple[int, int]:
    """(cycle, phase) of tick ``k``: cycle from 0 (counting on across blocks), phase 0 flexion /
    1 extension; (-1, -1) before the first cue, during rests and after the last cycle."""
    c, ph, _, _ = _place(k / clock[C_RATE] - clock[C_LEAD_IN], clock)
    return c, ph


@nb.njit(cache=True)
def rest_at(k: int, clock: np.ndarray) -> tuple[int, float]:
    """(rest index from 0, seconds since that rest began) of tick ``k``; (-1, 0.0) outside rests."""
    _, _, j, w = _place(k / clock[C_RATE] - clock[C_LEAD_IN], clock)
    return j, w


def cue_schedule(timing: TimingConfig, start: int = 0, stop: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Cycle (int32) and phase (int8) of ticks ``start`` to ``stop`` (default: the whole trial)."""
    stop = timing.n_ticks if stop is None else stop
    t = np.arange(start, stop) / timing.rate_hz - timing.lead_in_s
    first = np.zeros(t.size)
    resting = np.zeros(t.size, dtype=bool)
    if timing.has_rests:
        block_s = timing.block_cycles * timing.cycle_s + timing.rest_s
        j = np.minimum(np.floor(t / block_s), timing.n_rests)
        w = t - j * block_s
        resting = (j < timing.n_rests) & (w >= timing.block_cycles * timing.cycle_s)
        first = j * timing.block_cycles
        t = w
    c = np.floor(t / timing.cycle_s)
    cycle = (first + c).astype(np.int64)
    inside = (t >= 0) & (cycle < timing.cycles) & ~resting
    within = t - c * timing.cycle_s
    phase = np.where(within < timing.flexion_s, 0, 1)
    return np.where(inside, cycle, -1).astype(np.int32), np.where(inside, phase, -1).astype(np.int8)


def _tick(t_s: float, rate: float) -> int:
    """The first tick at or after ``t_s`` (the tick the clock above first places past it)."""
    return int(math.ceil(t_s * rate - 1e-9))


def cue_list(timing: TimingConfig) -> list[tuple[int, str]]:
    """(tick, what the subject hears) at every phase change of the protocol clock, the same
    clock the loop records: the tare, each bend and straightening, each rest (announced as it
    starts, with its re-zero, and before the next block), the end."""
    rate = timing.rate_hz
    n = timing.cycles
    tare = int(round(timing.tare_s * rate))
    cues = [
        (0, "stand upright and still: taring, the drive is disabled"),
        (tare, "tare done: the drive is enabled and the assistance ramps in; stay upright"),
    ]
    for c in range(n):
        t0 = timing.cycle_start_s(c)
        cues.append((_tick(t0, rate), f"cycle {c + 1}/{n}: bend forward"))
        cues.append((_tick(t0 + timing.flexion_s, rate), f"cycle {c + 1}/{n}: straighten up"))
    for j in range(timing.n_rests):
        t0 = timing.rest_start_s(j)
        done = (j + 1) * timing.block_cycles
        cues.append(
            (
                _tick(t0, rate),
                f"rest {j + 1}/{timing.n_rests} after cycle {done}/{n}: stand upright and still for "
                f"{timing.rest_s:g} s; the assistance ramps down and the load cell is re-zeroed",
            )
        )
        cues.append(
            (
                _tick(t0 + timing.rest_s - timing.ramp_s, rate),
                f"re-zero done: the assistance ramps back in; stay upright, cycle {done + 1}/{n} comes next",
            )
        )
    cues.append((_tick(timing.cycle_start_s(n), rate), "last cycle done: stand upright and still"))
    return sorted(cues, key=lambda c: c[0])


CueFn = Callable[[str], None]  #: tells the subject one cue (a line on a terminal, a speech engine)


def stderr_cue(text: str) -> None:
    """The default cue: one line on standard error (a progress bar prints it above itself)."""
    sys.stderr.write(f"cue: {text}\n")
    sys.stderr.flush()


class CueSpeaker:
    """Tells the subject the protocol's cues (:func:`cue_list`) at their ticks.

    The control loop calls :meth:`tick` once per tick: it compares the tick with the next cue's
    and, at a phase change, wakes the speaker's thread, which calls ``fn``. A slow terminal or a
    speech engine never holds up the tick, and the thread sleeps, without waking, between cues.
    A cue ``fn`` raises for is dropped (the trial goes on)."""

    def __init__(self, timing: TimingConfig, fn: CueFn) -> None:
        self.cues = cue_list(timing)
        self._fn = fn
        self._due = 0  #: cues whose tick has come (set by the loop's thread)
        self._told = 0  #: cues told (by the speaker's thread)
        self._next_tick = self.cues[0][0] if self.cues else -1
        self._wake = threading.Event()
        self._closing = False
        self._thread = threading.Thread(target=self._run, name="cues", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def tick(self, k: int) -> None:
        """Tick ``k`` runs now: tell every cue whose tick has come."""
        if 0 <= self._next_tick <= k:
            cues, due = self.cues, self._due
            while due < len(cues) and cues[due][0] <= k:
                due += 1
            self._due = due
            self._next_tick = cues[due][0] if due < len(cues) else -1
            self._wake.set()

    def close(self) -> None:
        """Tell what is due, then end the thread."""
        self._closing = True
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)

    @property
    def told(self) -> int:
        return self._told

    def _run(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            while self._told < self._due:
                text = self.cues[self._told][1]
                self._told += 1
                with contextlib.suppress(Exception):
                    self._fn(text)
            if self._closing:
                return
