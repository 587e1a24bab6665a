"""The compiled in-place rounding of a batch (exo_cli/trial/stored.py) gives the same bits as the
trial file's own rounding (layout.quantize): halves, signs, NaN, infinities, values too large for
the step, channels without a step, and rows past a trial's end left as they were."""

from __future__ import annotations

import numpy as np

from exo_cli.trial.layout import as_stored, quantize
from exo_cli.trial.schema import SIGNALS
from exo_cli.trial.stored import precisions, quantize_rows


def _values(rng: np.random.Generator, n: int, p: float) -> np.ndarray:
    k = rng.integers(-(2**20), 2**20, n).astype(np.float64)
    v = np.concatenate(
        [
            rng.normal(0.0, 1e3 * p, n),  # ordinary values
            (k + 0.5) * p,  # exact halves: to even, as numpy's round
            -(k + 0.5) * p,
            rng.normal(0.0, 0.3 * p, n),  # rounded to zero (signed)
            np.array([0.0, -0.0, np.nan, np.inf, -np.inf, 2.0**52 * p, -(2.0**52) * p, 2.0**60 * p, 1e300]),
            np.nextafter(2.0**52 * p, 0.0) * np.array([1.0, -1.0]),
        ]
    )
    return v


def test_the_same_bits_as_the_files_rounding() -> None:
    rng = np.random.default_rng(7)
    for p in (7.62939453125e-06, 0.0009765625, 6.103515625e-05, 1.0, 2.0**-30):
        v = _values(rng, 500, p)
        data = v.reshape(1, -1, 1).copy()
        quantize_rows(data, np.array([v.size]), np.array([p]))
        assert data.ravel().tobytes() == quantize(v, p).tobytes(), p


def test_a_batch_as_stored_channel_by_channel() -> None:
    """A (batch, rows, channels) block of /signals: each trial's rows as as_stored gives them,
    the rows after a trial's end untouched, the channels without a precision exact."""
    rng = np.random.default_rng(3)
    data = rng.normal(0.0, 10.0, (3, 400, len(SIGNALS)))
    data[1, 17, 5] = np.nan
    rows = np.array([400, 250, 0])
    before = data.copy()
    quantize_rows(data, rows, precisions(SIGNALS))
    for b in range(3):
        n = int(rows[b])
        want = as_stored({"signals": {ch.name: before[b, :n, i] for i, ch in enumerate(SIGNALS)}})["signals"]
        for i, ch in enumerate(SIGNALS):
            assert data[b, :n, i].tobytes() == want[ch.name].tobytes(), (b, ch.name)
        assert data[b, n:].tobytes() == before[b, n:].tobytes()
    assert np.isnan(data[1, 17, 5])
    assert np.isnan(precisions(SIGNALS)[0])  # time: no precision, exact
