"""A batch's trials taken out of the sample buffer as a trial file stores them, compiled.

A sweep keeps its trials in memory and rounds them as ``run-trial`` would write them
(:func:`exo_cli.trial.layout.as_stored`, design/trial-format.md "Storage"). Through numpy that is
a strided copy per channel (each reads the whole trial) and half a dozen temporary arrays per
channel, about 20 ms for one 10-cycle trial (83 000 rows), a tenth of the trial's simulation;
here one pass per trial does both, element by element (the same IEEE operations in the same
order: the same bits, see tests/trial/test_stored.py). :func:`stored_ring_into` does the same
for rows still in the loop's ring, as they come (:mod:`exo_cli.run.batch_sink`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numba as nb
import numpy as np

from exo_cli.trial.schema import Channel


def precisions(channels: Sequence[Channel]) -> np.ndarray:
    """Each channel's storage step, NaN where it has none (stored exactly)."""
    return np.array([np.nan if ch.precision is None else ch.precision for ch in channels], dtype=np.float64)


def stored_channels(data: np.ndarray, b: int, rows: int, step: np.ndarray) -> list[np.ndarray]:
    """Trial ``b``'s first ``rows`` rows of ``data`` (batch, rows, channels) rounded as
    :func:`exo_cli.trial.layout.quantize` rounds them (halves to even; NaN, infinities and values
    from 2^52 x the step on unchanged; a channel whose step is NaN exact): one new array per
    channel, as a copy of each channel would give them. One pass over the trial's rows, where a
    copy per channel reads them all once per channel."""
    outs = tuple(np.empty(rows) for _ in range(data.shape[2]))
    if outs:
        _stored_into(data, b, rows, step, outs)
    return list(outs)


@nb.njit(cache=True)
def _reciprocals(step: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """1 / step where the step is a power of two (then v / step and v x (1 / step) are the same
    scaling by a power of two, exact either way, and the product is several times cheaper), NaN
    elsewhere (divide). The schema's steps are all powers of two (trial-format.md)."""
    inv = np.full(step.shape[0], np.nan)
    for c in range(step.shape[0]):
        p = step[c]
        if p == p and p > 0.0 and math.frexp(p)[0] == 0.5 and math.isfinite(1.0 / p):
            inv[c] = 1.0 / p
    return inv


@nb.njit(cache=True, inline="always")
def _stored_value(v: float, p: float, inv: float) -> float:  # pragma: no cover - compiled
    """``v`` rounded to the step ``p`` as :func:`exo_cli.trial.layout.quantize` rounds it
    (``inv``: :func:`_reciprocals`)."""
    if p == p and abs(v) < 2.0**52 * p:
        return float(np.rint(v * inv if inv == inv else v / p) * p)
    return v


@nb.njit(cache=True)
def _stored_into(
    data: np.ndarray, b: int, rows: int, step: np.ndarray, outs: tuple[np.ndarray, ...]
) -> None:  # pragma: no cover - compiled
    inv = _reciprocals(step)
    for k in range(rows):
        for c in range(data.shape[2]):
            outs[c][k] = _stored_value(data[b, k, c], step[c], inv[c])


@nb.njit(cache=True)
def stored_ring_into(
    ring: np.ndarray, k0: int, k1: int, step: np.ndarray, outs: Any
) -> None:  # pragma: no cover - compiled
    """Rows ``k0`` up to ``k1`` of every trial of a ring ``(batch, capacity, channels)`` (row
    ``k`` in slot ``k % capacity``, as the control loop records them) rounded as
    :func:`stored_channels` rounds them, into row ``k`` of the trial's channels: ``outs[b]`` a
    tuple of one array per channel (a ``numba.typed.List`` of them, one per trial)."""
    cap = ring.shape[1]
    inv = _reciprocals(step)
    for b in range(ring.shape[0]):
        out = outs[b]
        for k in range(k0, k1):
            s = k % cap
            for c in range(ring.shape[2]):
                out[c][k] = _stored_value(ring[b, s, c], step[c], inv[c])
