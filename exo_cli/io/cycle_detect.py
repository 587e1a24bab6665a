"""Stoop cycles from the trunk angle, for recordings without a cycle column (``exo import``).

A cycle is one excursion of the trunk angle above ``high_rad``; with hysteresis, it ends only
when the angle falls back to ``low_rad`` or below, so noise around either threshold does not
split or merge cycles. The cycle runs from the last sample at or below ``low_rad`` before the
excursion to the sample before the first one at or below ``low_rad`` after it. Flexion runs to
the peak of the angle (included), extension after it (paper Sec. VI: flex, then extend).
An excursion cut by the start or the end of the recording is not a cycle.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def detect_cycles(
    angle_rad: ArrayLike, high_rad: float, low_rad: float, min_samples: int = 1
) -> tuple[NDArray[np.int32], NDArray[np.int8]]:
    """``(cycle, phase)`` columns for a trunk angle (module docstring for the rule): cycle index
    from 0 inside cycles, -1 outside; phase 0 flexion, 1 extension, -1 outside. Excursions
    shorter than ``min_samples`` are not cycles."""
    if not low_rad < high_rad:
        raise ValueError("low_rad must be below high_rad")
    a = np.asarray(angle_rad, dtype=np.float64).ravel()
    n = a.size
    cycle = np.full(n, -1, dtype=np.int32)
    phase = np.full(n, -1, dtype=np.int8)
    if n < 2:
        return cycle, phase
    rest = np.flatnonzero(a <= low_rad)  # sorted sample indices at rest
    ups = np.flatnonzero((a[1:] > high_rad) & (a[:-1] <= high_rad)) + 1  # rising through high
    k = 0
    next_free = 0  # a cycle may not start before the previous one ended
    for u in ups:
        if u < next_free:
            continue  # still inside the previous excursion (it has not come back to rest)
        j = int(np.searchsorted(rest, u))
        if j == 0:
            continue  # no rest before it: cut by the start of the recording
        start = int(rest[j - 1])
        if j >= rest.size:
            break  # never back to rest: cut by the end of the recording
        end = int(rest[j])  # first rest sample after the excursion (not in the cycle)
        next_free = end
        if end - start < min_samples:
            continue
        peak = start + int(np.argmax(a[start:end]))
        cycle[start:end] = k
        phase[start : peak + 1] = 0
        phase[peak + 1 : end] = 1
        k += 1
    return cycle, phase


def phase_from_peak(angle_rad: ArrayLike, cycle: ArrayLike) -> NDArray[np.int8]:
    """The phase column of given cycles: flexion up to each cycle's peak angle, extension after."""
    from exo_cli.analysis.cycles import cycle_spans

    a = np.asarray(angle_rad, dtype=np.float64).ravel()
    c = np.asarray(cycle)
    phase = np.full(a.size, -1, dtype=np.int8)
    spans = cycle_spans(c)
    if spans.contiguous:  # each cycle one run: slices, O(n)
        for first, last in zip(spans.first, spans.last, strict=True):
            peak = int(first) + int(np.argmax(a[first : last + 1]))
            phase[first : peak + 1] = 0
            phase[peak + 1 : last + 1] = 1
        return phase
    for cid in spans.ids:
        idx = np.flatnonzero(c == cid)
        peak = idx[int(np.argmax(a[idx]))]
        phase[idx[idx <= peak]] = 0
        phase[idx[idx > peak]] = 1
    return phase
