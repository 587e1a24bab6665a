"""The ring buffer that the control loop fills and the writer drains (:class:`SampleBuffer`),
in this process's memory or in memory shared with the writer process; h5py is never called here.

The buffer is a ring (:class:`SampleBuffer`): row ``k`` lives in slot ``k % capacity``, so an
hour or a day takes the memory of ``capacity`` rows. The writer publishes how many rows it has
flushed (``consumed``); the loop never writes a slot whose row is not yet in the file.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Sequence
from typing import Any

import numpy as np

from exo_cli.trial.schema import SIGNALS, TIMING, TRUTH, Channel


class SampleBuffer:
    """Rows for a batch of trials, filled by the control loop: a ring of ``capacity`` rows.

    ``data[group]`` is one float64 array ``(batch, capacity, channels)`` in the channel order of
    :mod:`exo_cli.trial.schema` (integer channels are stored exactly as floats and cast when
    written). Row ``k`` lives in slot ``k % capacity``. The loop writes row ``k`` and then sets
    ``count = k + 1``; rows below ``count`` are final and may be read by the writer. The writer
    sets ``consumed`` to the rows it has flushed to every file: the loop may overwrite the slot
    of row ``k - capacity`` only when ``consumed`` has passed it (:meth:`room`). ``end[b]`` is
    where trial ``b`` ends (a trial stopped early ends before the others). With ``shared=True``
    every array, the counters included, lives in memory that a writer process started with
    :meth:`shared_parts` sees. A buffer with ``capacity`` at least the trial's rows (sweeps) never
    wraps and can be read whole (:meth:`column`).
    """

    def __init__(
        self,
        data: dict[str, np.ndarray],
        channels: dict[str, tuple[Channel, ...]],
        capacity: int,
        end: np.ndarray,
        counter: np.ndarray | None = None,
        raw: dict[str, Any] | None = None,
    ) -> None:
        self.data = data
        self.channels = channels
        self.capacity = capacity
        self.end = end
        #: [0] rows recorded (count), [1] rows flushed to every file (consumed)
        self.counter = np.zeros(2, dtype=np.int64) if counter is None else counter
        self._raw = raw

    @property
    def count(self) -> int:
        return int(self.counter[0])

    @count.setter
    def count(self, value: int) -> None:
        # the rows below it are written before it (x86-64 keeps stores in order, so a writer
        # process that reads the count first sees them)
        self.counter[0] = value

    @property
    def consumed(self) -> int:
        return int(self.counter[1])

    @consumed.setter
    def consumed(self, value: int) -> None:
        self.counter[1] = value

    def room(self) -> int:
        """The first row the loop may not record yet: its slot still holds an unflushed row."""
        return int(self.counter[1]) + self.capacity

    @property
    def shared(self) -> bool:
        return self._raw is not None

    @classmethod
    def allocate(cls, batch: int, capacity: int, groups: Sequence[str], *, shared: bool = False) -> SampleBuffer:
        tables = {"signals": SIGNALS, "truth": TRUTH, "timing": TIMING}
        channels = {g: tables[g] for g in groups}
        shapes = {g: (batch, capacity, len(tables[g])) for g in groups}
        if not shared:
            data = {g: np.zeros(shape) for g, shape in shapes.items()}
            return cls(data=data, channels=channels, capacity=capacity, end=np.full(batch, np.iinfo(np.int64).max))
        ctx = mp.get_context("spawn")
        raw: dict[str, Any] = {g: ctx.RawArray("d", int(np.prod(shape))) for g, shape in shapes.items()}
        raw["end"] = ctx.RawArray("q", batch)
        raw["counter"] = ctx.RawArray("q", 2)
        return cls._from_raw(raw, groups, batch, capacity, fill_end=True)

    @classmethod
    def _from_raw(
        cls, raw: dict[str, Any], groups: Sequence[str], batch: int, capacity: int, fill_end: bool = False
    ) -> SampleBuffer:
        tables = {"signals": SIGNALS, "truth": TRUTH, "timing": TIMING}
        data = {g: np.frombuffer(raw[g], dtype=np.float64).reshape(batch, capacity, len(tables[g])) for g in groups}
        end = np.frombuffer(raw["end"], dtype=np.int64)
        if fill_end:
            end[:] = np.iinfo(np.int64).max
        counter = np.frombuffer(raw["counter"], dtype=np.int64)
        return cls(
            data=data, channels={g: tables[g] for g in groups}, capacity=capacity, end=end, counter=counter, raw=raw
        )

    def shared_parts(self) -> tuple[dict[str, Any], list[str], int, int]:
        """What a spawned process needs to map this buffer (:meth:`from_shared_parts`)."""
        if self._raw is None:
            raise ValueError("this buffer is not in shared memory (allocate it with shared=True)")
        return self._raw, list(self.data), int(self.end.shape[0]), self.capacity

    @classmethod
    def from_shared_parts(cls, parts: tuple[dict[str, Any], list[str], int, int]) -> SampleBuffer:
        raw, groups, batch, capacity = parts
        return cls._from_raw(raw, groups, batch, capacity)

    def stop_at(self, b: int) -> int:
        """Rows of trial ``b`` that are final now."""
        return int(min(self.count, self.end[b]))

    def rows(self, b: int, start: int, stop: int) -> dict[str, dict[str, np.ndarray]]:
        """Copies of rows ``start:stop`` of trial ``b``, by group and channel (they must still be
        in the ring: the last ``capacity`` rows recorded)."""
        if stop > start and (start < self.count - self.capacity or stop > self.count):
            raise ValueError(
                f"rows {start}:{stop} are not in the ring (it holds rows {max(0, self.count - self.capacity)}"
                f":{self.count})"
            )
        cap = self.capacity
        i0, i1 = start % cap if stop > start else 0, (stop - 1) % cap + 1 if stop > start else 0
        out: dict[str, dict[str, np.ndarray]] = {}
        for g, arr in self.data.items():
            wraps = stop - start > 0 and i1 <= i0  # round the end of the ring
            block = np.concatenate((arr[b, i0:], arr[b, :i1])) if wraps else arr[b, i0:i1]
            out[g] = {ch.name: block[:, i].astype(ch.dtype) for i, ch in enumerate(self.channels[g])}
        return out

    def time_at(self, b: int, row: int) -> float:
        """``time`` (s) of row ``row`` of trial ``b`` (0 before the first row)."""
        return float(self.data["signals"][b, row % self.capacity, 0]) if row >= 0 and self.count else 0.0

    def column(self, group: str, name: str) -> np.ndarray:
        """A ``(batch, count)`` view of one channel (a buffer that has not wrapped)."""
        if self.count > self.capacity:
            raise ValueError("the ring has wrapped: read the trial from its file")
        names = [ch.name for ch in self.channels[group]]
        return self.data[group][:, : self.count, names.index(name)]
