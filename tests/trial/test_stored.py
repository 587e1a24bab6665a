"""The compiled rounding of a batch's trials (exo_cli/trial/stored.py) gives the same bits as the
trial file's own rounding (layout.quantize, as_stored): halves, signs, NaN, infinities, values too
large for the step, channels without a step, only the trial's own rows."""

from __future__ import annotations

import numpy as np

from exo_cli.trial.layout import as_stored, quantize
from exo_cli.trial.schema import SIGNALS
from exo_cli.trial.stored import precisions, stored_channels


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
    # the schema's steps (powers of two: a product by the reciprocal) and others (a division)
    for p in (7.62939453125e-06, 0.0009765625, 6.103515625e-05, 1.0, 2.0**-30, 1e-3, 0.3, 3.0 * 2.0**-20):
        v = _values(rng, 500, p)
        data = np.stack([np.zeros_like(v), v]).reshape(2, -1, 1)  # trial 1 of 2
        (out,) = stored_channels(data, 1, v.size, np.array([p]))
        assert out.tobytes() == quantize(v, p).tobytes(), p


def test_a_batch_as_stored_channel_by_channel() -> None:
    """A (batch, rows, channels) block of /signals: each trial's first rows as as_stored gives
    them, each channel its own contiguous array; the channels without a precision exact."""
    rng = np.random.default_rng(3)
    data = rng.normal(0.0, 10.0, (3, 400, len(SIGNALS)))
    data[1, 17, 5] = np.nan
    before = data.copy()
    step = precisions(SIGNALS)
    assert np.isnan(step[0])  # time: no precision, exact
    for b, n in enumerate((400, 250, 0)):
        out = stored_channels(data, b, n, step)
        assert len(out) == len(SIGNALS) and all(a.shape == (n,) and a.flags.owndata for a in out)
        want = as_stored({"signals": {ch.name: before[b, :n, i] for i, ch in enumerate(SIGNALS)}})["signals"]
        for i, ch in enumerate(SIGNALS):
            assert out[i].tobytes() == want[ch.name].tobytes(), (b, ch.name)
    assert data.tobytes() == before.tobytes()  # the buffer itself untouched
    assert np.isnan(stored_channels(data, 1, 250, step)[5][17])
