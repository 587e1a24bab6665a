"""The protocol clock: which cycle and phase every tick belongs to, and the standing rests between
blocks of cycles, in constant memory.

The loop asks for one tick at a time (:func:`cue_at`, :func:`rest_at`), so an hour or a day of
cycles costs no more memory than ten (a table of every tick was 13 bytes per tick: 47 MB for an
hour). :func:`cue_schedule` gives the same values for a range of ticks, for analysis and tests;
:func:`cue_list` is what the subject is told and when (the rig speaks it from its cue thread).

Timeline (``TimingConfig``): the lead-in (tare, ramp-in), then blocks of ``block_cycles``
cycles, a rest of ``rest_s`` after every block but the last, the lead-out. The cycle index
counts on across blocks; outside cycles (lead-in, rests, lead-out) cycle and phase are -1.
"""

from __future__ import annotations

import math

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
