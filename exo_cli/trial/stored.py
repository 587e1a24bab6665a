"""A batch's trials taken out of the sample buffer as a trial file stores them, compiled.

A sweep keeps its trials in memory and rounds them as ``run-trial`` would write them
(:func:`exo_cli.trial.layout.as_stored`, design/trial-format.md "Storage"). Through numpy that is
a strided copy per channel (each reads the whole trial) and half a dozen temporary arrays per
channel, about 20 ms for one 10-cycle trial (83 000 rows), a tenth of the trial's simulation;
here one pass per trial does both, element by element (the same IEEE operations in the same
order: the same bits, see tests/trial/test_stored.py).
"""

from __future__ import annotations

from collections.abc import Sequence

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
def _stored_into(
    data: np.ndarray, b: int, rows: int, step: np.ndarray, outs: tuple[np.ndarray, ...]
) -> None:  # pragma: no cover - compiled
    for k in range(rows):
        for c in range(data.shape[2]):
            v = data[b, k, c]
            p = step[c]
            if p == p and abs(v) < 2.0**52 * p:
                v = np.rint(v / p) * p
            outs[c][k] = v
