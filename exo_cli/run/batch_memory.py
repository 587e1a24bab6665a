"""The sample buffer of a batch of simulated trials, kept from one batch to the next by a process
that runs batch after batch (a sweep's worker: ``run_batch(reuse_buffer=True)``).

The buffer is the loop's ring (:mod:`exo_cli.run.batch_sink`: about a thousand rows, 12 MB for
100 trials); a kept one is already mapped and in the cache. The loop writes every row it counts
and nothing reads a row it did not count, so the old rows need no clearing; the trials have
arrays of their own (:class:`~exo_cli.run.batch_sink.BatchSink`), so no trial shares the buffer
with the next batch.
"""

from __future__ import annotations

import numpy as np

from exo_cli.trial.buffer import SampleBuffer

#: the kept sample buffer (at most one)
_BUFFER: list[SampleBuffer] = []


def sample_buffer(batch: int, ticks: int, groups: list[str], reuse: bool) -> SampleBuffer:
    """A sample buffer for ``batch`` trials of ``ticks`` rows (a ring's capacity); ``reuse``: the
    kept one, if it has the groups and the rows and at least the trials (else a new one, kept in
    its place)."""
    if not reuse:
        release()
        return SampleBuffer.allocate(batch, ticks, groups)
    old = _BUFFER.pop() if _BUFFER else None
    if old is None or list(old.data) != groups or old.capacity != ticks or old.end.shape[0] < batch:
        del old  # freed before the new one is mapped
        kept = SampleBuffer.allocate(batch, ticks, groups)
    else:
        kept = old
    _BUFFER.append(kept)
    return SampleBuffer(
        data={g: a[:batch] for g, a in kept.data.items()},
        channels=kept.channels,
        capacity=ticks,
        end=np.full(batch, np.iinfo(np.int64).max),
    )


def release() -> None:
    """Free the kept sample buffer."""
    _BUFFER.clear()
