"""The protocol clock: which cycle and phase every tick belongs to, in constant memory.

The loop asks for one tick at a time (:func:`cue_at`), so an hour or a day of cycles costs no
more memory than ten (a table of every tick was 13 bytes per tick: 47 MB for an hour).
:func:`cue_schedule` gives the same values for a range of ticks, for analysis and tests.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from exo_cli.protocol.schema import TimingConfig


def clock_params(timing: TimingConfig) -> np.ndarray:
    """The protocol clock as the compiled :func:`cue_at` takes it."""
    return np.array(
        [timing.rate_hz, timing.lead_in_s, timing.cycle_s, timing.flexion_s, float(timing.cycles)], dtype=np.float64
    )


@nb.njit(cache=True)
def cue_at(k: int, clock: np.ndarray) -> tuple[int, int]:
    """(cycle, phase) of tick ``k``: cycle from 0, phase 0 flexion / 1 extension; (-1, -1)
    before the first cue and after the last cycle."""
    rate, lead_in, cycle_s, flexion_s, cycles = clock[0], clock[1], clock[2], clock[3], clock[4]
    t = k / rate - lead_in
    if t < 0.0:
        return -1, -1
    c = math.floor(t / cycle_s)
    if c >= cycles:
        return -1, -1
    within = t - c * cycle_s
    return int(c), 0 if within < flexion_s else 1


def cue_schedule(timing: TimingConfig, start: int = 0, stop: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Cycle (int32) and phase (int8) of ticks ``start`` to ``stop`` (default: the whole trial)."""
    stop = timing.n_ticks if stop is None else stop
    t = np.arange(start, stop) / timing.rate_hz - timing.lead_in_s
    cycle = np.floor(t / timing.cycle_s).astype(np.int64)
    inside = (t >= 0) & (cycle < timing.cycles)
    within = t - cycle * timing.cycle_s
    phase = np.where(within < timing.flexion_s, 0, 1)
    return np.where(inside, cycle, -1).astype(np.int32), np.where(inside, phase, -1).astype(np.int8)
