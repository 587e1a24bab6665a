"""A whole batch's samples rounded in place as a trial file stores them, in one compiled pass.

A sweep keeps its trials in memory and rounds them as ``run-trial`` would write them
(:func:`exo_cli.trial.layout.as_stored`, design/trial-format.md "Storage"). Through numpy that is
half a dozen temporary arrays per channel and trial, about 12 ms for one 10-cycle trial (83 000
rows), a twentieth of the trial's simulation; here the same arithmetic, element by element, on
the sample buffer itself (the same IEEE operations in the same order: the same bits, see
tests/trial/test_stored.py).
"""

from __future__ import annotations

from collections.abc import Sequence

import numba as nb
import numpy as np

from exo_cli.trial.schema import Channel


def precisions(channels: Sequence[Channel]) -> np.ndarray:
    """Each channel's storage step, NaN where it has none (stored exactly)."""
    return np.array([np.nan if ch.precision is None else ch.precision for ch in channels], dtype=np.float64)


@nb.njit(cache=True)
def quantize_rows(data: np.ndarray, rows: np.ndarray, step: np.ndarray) -> None:  # pragma: no cover - compiled
    """Round ``data[b, :rows[b], c]`` to the nearest multiple of ``step[c]`` in place, as
    :func:`exo_cli.trial.layout.quantize` does: halves to even, NaN, infinities and values from
    2^52 x ``step`` on unchanged; a channel whose step is NaN untouched."""
    for b in range(data.shape[0]):
        for k in range(min(rows[b], data.shape[1])):
            row = data[b, k]
            for c in range(data.shape[2]):
                p = step[c]
                if p != p:
                    continue
                v = row[c]
                if abs(v) < 2.0**52 * p:
                    row[c] = np.rint(v / p) * p
