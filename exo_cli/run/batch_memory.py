"""The memory of a batch of simulated trials, kept from one batch to the next by a process that
runs batch after batch (a sweep's worker: ``run_batch(reuse_buffer=True)``).

A batch of a hundred 10-cycle trials needs 1.1 GB of sample buffer and as much again for the
trials' own samples. Mapping and zeroing a fresh gigabyte costs the kernel 0.6-1.3 s of CPU
(measured: first touch of np.zeros, with or without transparent huge pages), a twentieth of the
batch's simulation each time; a kept gigabyte costs nothing. Two kinds are kept:

- the sample buffer (:func:`sample_buffer`): the loop writes every row it counts and nothing
  reads a row it did not count, so its old rows need no clearing;
- the trials' sample blocks (:func:`trial_blocks`, one (channels, rows) block per trial, each
  channel a contiguous row): the trials of a batch are views of them, so they are reused only
  when no view of the last batch is alive any more (a view holds a reference to the array it
  views, counted exactly by CPython); otherwise a new block is taken and the old one lives on
  for as long as its views do. A trial is never overwritten by a later batch.
"""

from __future__ import annotations

import sys

import numpy as np

from exo_cli.trial.buffer import SampleBuffer

#: the kept sample buffer (at most one)
_BUFFER: list[SampleBuffer] = []
#: the kept trials' sample blocks, by group (batch, channels, padded rows)
_BLOCKS: dict[str, np.ndarray] = {}

#: each channel's row of a block starts a multiple of 64 bytes into the block (numpy allocates
#: it aligned as a fresh array, so each row is aligned as a fresh copy of the channel would be:
#: numpy's and BLAS's loops may take another path on another alignment)
ALIGN = 8


def sample_buffer(batch: int, ticks: int, groups: list[str], reuse: bool) -> SampleBuffer:
    """A sample buffer for ``batch`` trials of ``ticks`` rows; ``reuse``: the kept one, if it has
    the groups and the rows and at least the trials (else a new one, kept in its place)."""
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


def trial_blocks(group: str, batch: int, channels: int, ticks: int) -> np.ndarray:
    """(batch, channels, at least ``ticks``) float64 for the trials' samples of ``group``: the
    kept block if it is large enough and no view of it is alive, else a new one, kept."""
    padded = -(-ticks // ALIGN) * ALIGN
    old = _BLOCKS.pop(group, None)
    if old is not None and (old.shape[0] < batch or old.shape[1:] != (channels, padded) or not _unviewed(old)):
        old = None  # dropped here; alive only through its views, if any
    block = old if old is not None else np.empty((batch, channels, padded))
    _BLOCKS[group] = block
    return block[:batch]


def release() -> None:
    """Free the kept memory (the trials that view a block keep it alive on their own)."""
    _BUFFER.clear()
    _BLOCKS.clear()


def _unviewed(arr: np.ndarray) -> bool:
    """No view of ``arr`` is alive: the only references are the caller's, this argument and
    getrefcount's own (each numpy view refers to the array that owns the memory)."""
    return sys.getrefcount(arr) <= 3
