"""Where a batch's loop puts its trials: each row rounded as stored, into the trial's own
channels, as the loop records it (in place of a trial file's writer).

A sweep keeps its trials in memory. The loop records into a ring of a few hundred rows (a
:class:`~exo_cli.trial.buffer.SampleBuffer`, as for a trial file), and :class:`BatchSink`, the
ring's writer, takes the rows out every :data:`DRAIN_ROWS` ticks, rounded to each channel's
storage step (:func:`exo_cli.trial.stored.stored_ring_into`), into one array per channel and
trial. So the rows are read back while they are still in the cache, and a worker needs no sample
buffer as long as the trials (100 trials of 83 s were 1 GB of it, mapped and zeroed by the kernel
on first touch, beside the trials' own 1 GB).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numba.typed import List

from exo_cli.trial.buffer import SampleBuffer
from exo_cli.trial.layout import STORAGE
from exo_cli.trial.stored import precisions, stored_ring_into

#: the ring's rows besides a stop's reserve (the loop keeps ``hold_ticks + 2`` rows for a stop)
RING_ROWS = 1024
#: rows taken out of the ring at a time (the compiled block runs up to 250 ticks between looks)
DRAIN_ROWS = 512


def ring_rows(hold_ticks: int) -> int:
    """The ring's capacity for a loop that keeps ``hold_ticks + 2`` rows for a stop."""
    return RING_ROWS + hold_ticks + 2


class BatchSink:
    """The writer of a batch's ring (the control loop's writer interface): every row the loop
    records goes, rounded as stored, into row ``k`` of the trial's channels (``outs``)."""

    #: set by the loop (a simulated loop drains in its own thread)
    inline = True
    #: never fails (memory is allocated before the loop starts)
    error: str | None = None

    def __init__(self, buffer: SampleBuffer, ticks: int) -> None:
        self.buffer = buffer
        self.ticks = ticks
        batch = buffer.end.shape[0]
        self.steps: dict[str, np.ndarray] = {}
        self.outs: dict[str, List] = {}
        for g, channels in buffer.channels.items():
            # rounded as the file stores them (layout.as_stored): each channel's step, NaN where exact
            self.steps[g] = precisions(channels) if STORAGE.compress else np.full(len(channels), np.nan)
            outs = List()
            for _ in range(batch):
                outs.append(tuple(np.empty(ticks) for _ in channels))
            self.outs[g] = outs

    def drain_now(self) -> None:
        """Take every recorded row out of the ring."""
        buffer = self.buffer
        k0, k1 = buffer.consumed, min(buffer.count, self.ticks)
        if k1 > k0:
            for g, ring in buffer.data.items():
                stored_ring_into(ring, k0, k1, self.steps[g], self.outs[g])
            buffer.consumed = k1

    def drain_if_due(self) -> None:
        if self.buffer.count - self.buffer.consumed >= DRAIN_ROWS:
            self.drain_now()

    def make_room(self, row: int, timeout_s: float) -> bool:
        """Row ``row`` fits in the ring once every recorded row is out."""
        self.drain_now()
        return self.buffer.room() > row

    def event(self, b: int | None, t: float, k: int, kind: str, message: str) -> None:
        """The loop's events: a batch's trials take theirs from the loop's result."""

    def set_group_attrs(self, b: int, group: str, attrs: Mapping[str, Any]) -> None:
        """A real-time loop's attributes (a batch never runs in real time)."""

    def channels(self, group: str, b: int, rows: int) -> dict[str, np.ndarray]:
        """Trial ``b``'s first ``rows`` rows of ``group``, channel by channel (after the loop and a
        last :meth:`drain_now`), each in the channel's dtype."""
        out = {}
        for a, ch in zip(self.outs[group][b], self.buffer.channels[group], strict=True):
            a = a if rows == a.shape[0] else a[:rows].copy()  # a trial stopped early: its own rows
            out[ch.name] = a if a.dtype == ch.dtype else a.astype(ch.dtype)
        return out
