"""Write ``exo-trial/1`` files incrementally and crash-safely.

Design (``design/engineering-notes.md``): h5py is never called from the control loop. The loop
fills preallocated numpy arrays (:class:`SampleBuffer`) and bumps a row count; a writer thread
(:class:`BackgroundWriter`) appends the new rows to every file and flushes at a fixed wall-time
interval (0.1 s by default, at most 0.5 s), so a killed process loses at most one interval. Files
are uncompressed while written (a compressed flush costs milliseconds) and use HDF5's earliest
file format: every tool reads it (Debian's HDF5 1.10 ``h5dump`` included), and unlike the 1.10
format's superblock it has no "open for writing" flag that would lock a crashed file against
readers until ``h5clear``.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import h5py
import numpy as np

from exo_cli.errors import OutputExistsError
from exo_cli.trial.schema import (
    EVENT_DTYPE,
    REQUIRED_SIGNALS,
    SCHEMA,
    SIGNALS,
    STATUS_ABORTED,
    STATUS_COMPLETE,
    STATUS_RUNNING,
    TIMING,
    TRUTH,
    Channel,
)

CHUNK_ROWS = 4096
_KIND_BYTES = EVENT_DTYPE["kind"].itemsize
_MESSAGE_BYTES = EVENT_DTYPE["message"].itemsize


def stored_event(event: tuple[float, int, str, str]) -> tuple[float, int, str, str]:
    """``event`` as the event table keeps it (its texts cut to the field widths), as
    :meth:`TrialWriter.event_rows` reads it back."""
    t, k, kind, msg = event
    cut = (kind.encode()[:_KIND_BYTES], msg.encode()[:_MESSAGE_BYTES])
    return float(t), int(k), cut[0].decode(errors="replace"), cut[1].decode(errors="replace")
LIBVER = ("earliest", "v110")


class TrialWriter:
    """One trial file, open for appending. Not thread-safe: one thread calls it."""

    def __init__(
        self,
        path: str | Path,
        attrs: Mapping[str, Any],
        *,
        truth: bool,
        timing: bool,
        overwrite: bool = False,
        fsync: bool = False,
    ) -> None:
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise OutputExistsError(f"{self.path}: the file exists; use --force to overwrite it.")
        if overwrite and self.path.exists():
            self.path.unlink()
        self.fsync = fsync
        self._f = h5py.File(self.path, "x", libver=LIBVER)
        for key, value in attrs.items():
            self._f.attrs[key] = value
        self._f.attrs["schema"] = SCHEMA
        self._f.attrs["status"] = STATUS_RUNNING
        self._f.attrs["abort_reason"] = ""
        self._groups: list[tuple[str, tuple[Channel, ...]]] = [("signals", SIGNALS)]
        if truth:
            self._groups.append(("truth", TRUTH))
        if timing:
            self._groups.append(("timing", TIMING))
        self._ds: dict[str, h5py.Dataset] = {}
        for gname, channels in self._groups:
            grp = self._f.create_group(gname)
            for ch in channels:
                ds = grp.create_dataset(ch.name, shape=(0,), maxshape=(None,), dtype=ch.dtype, chunks=(CHUNK_ROWS,))
                ds.attrs["unit"] = ch.unit
                ds.attrs["description"] = ch.description
                self._ds[f"{gname}/{ch.name}"] = ds
        ev = self._f.create_dataset("events", shape=(0,), maxshape=(None,), dtype=EVENT_DTYPE, chunks=(64,))
        ev.attrs["description"] = "what the operator should know: stops, dropouts, faults"
        ev.attrs["time_unit"] = "s"
        self._events = ev
        self.rows = 0
        self.flush()

    @classmethod
    def reopen(cls, path: str | Path, *, fsync: bool = False) -> TrialWriter:
        """Open a ``running`` file this class created, to append to it (a writer process takes
        over a file the control process created and :meth:`detach`-ed)."""
        self = cls.__new__(cls)
        self.path = Path(path)
        self.fsync = fsync
        self._f = h5py.File(self.path, "r+", libver=LIBVER)
        if self._f.attrs.get("status") != STATUS_RUNNING:
            self._f.close()
            raise ValueError(f"{self.path}: not a trial being written")
        tables = {"signals": SIGNALS, "truth": TRUTH, "timing": TIMING}
        self._groups = [
            (g, chans) for g, chans in tables.items() if g in self._f and all(ch.name in self._f[g] for ch in chans)
        ]
        self._ds = {f"{g}/{ch.name}": self._f[g][ch.name] for g, chans in self._groups for ch in chans}
        self._events = self._f["events"]
        # a writer killed inside an append leaves some datasets longer: keep the rows all have
        self.rows = min(int(ds.shape[0]) for ds in self._ds.values())
        for ds in self._ds.values():
            if ds.shape[0] != self.rows:
                ds.resize((self.rows,))
        return self

    def detach(self) -> None:
        """Flush and close, leaving the file ``running`` for :meth:`reopen` in another process."""
        if self._f.id.valid:
            self.flush()
            self._f.close()

    @property
    def group_names(self) -> list[str]:
        return [g for g, _ in self._groups]

    def append(self, blocks: Mapping[str, Mapping[str, np.ndarray]]) -> None:
        """Append equal-length blocks: ``{"signals": {"time": arr, ...}, "truth": {...}}``."""
        n = None
        for gname, channels in self._groups:
            block = blocks[gname]
            for ch in channels:
                data: np.ndarray = np.asarray(block[ch.name], dtype=ch.dtype)
                if n is None:
                    n = data.shape[0]
                elif data.shape[0] != n:
                    raise ValueError(f"block '{gname}/{ch.name}' has {data.shape[0]} rows, not {n}")
        if not n:
            return
        for gname, channels in self._groups:
            block = blocks[gname]
            for ch in channels:
                ds = self._ds[f"{gname}/{ch.name}"]
                ds.resize((self.rows + n,))
                ds[self.rows :] = block[ch.name]
        self.rows += n

    def add_events(self, events: Sequence[tuple[float, int, str, str]]) -> None:
        if not events:
            return
        rows = np.array(
            [(t, k, kind.encode()[:_KIND_BYTES], msg.encode()[:_MESSAGE_BYTES]) for t, k, kind, msg in events],
            dtype=EVENT_DTYPE,
        )
        n0 = self._events.shape[0]
        self._events.resize((n0 + len(rows),))
        self._events[n0:] = rows

    def add_clock(self, trial_time_s: float, lsl_time_s: float) -> None:
        """Append one pair to ``/clock``: the LSL clock (``pylsl.local_clock()``, s) at trial time
        ``trial_time_s``, so that an XDF recording can be put on the trial's time base."""
        grp = self._f.require_group("clock")
        if "trial_time" not in grp:
            grp.attrs["description"] = "LSL clock (pylsl.local_clock) against trial time, at the start and every flush"
            for name, text in (("trial_time", "trial time, as /signals/time"), ("lsl_time", "the LSL clock then")):
                ds = grp.create_dataset(name, shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(256,))
                ds.attrs["unit"] = "s"
                ds.attrs["description"] = text
        n0 = grp["trial_time"].shape[0]
        for name, value in (("trial_time", trial_time_s), ("lsl_time", lsl_time_s)):
            grp[name].resize((n0 + 1,))
            grp[name][n0] = value

    def event_rows(self) -> list[tuple[float, int, str, str]]:
        """The events written so far, as :meth:`add_events` takes them (truncated as stored)."""
        if not self._events.shape[0]:
            return []
        return [
            (float(t), int(k), bytes(kind).decode(errors="replace"), bytes(msg).decode(errors="replace"))
            for t, k, kind, msg in self._events[()]
        ]

    def set_group_attrs(self, group: str, attrs: Mapping[str, Any]) -> None:
        grp = self._f.require_group(group)
        for key, value in attrs.items():
            grp.attrs[key] = value

    def set_attrs(self, attrs: Mapping[str, Any]) -> None:
        for key, value in attrs.items():
            self._f.attrs[key] = value

    def flush(self) -> None:
        # when the data last reached the file: a reader of a crashed file knows how fresh it is
        self._f.attrs["last_flush_unix_s"] = time.time()
        self._f.flush()
        if self.fsync:
            os.fsync(self._f.id.get_vfd_handle())

    def close(self, status: str, reason: str = "") -> None:
        """Set the final status (``complete`` or ``aborted``) and close the file."""
        if not self._f.id.valid:
            return
        if status not in (STATUS_COMPLETE, STATUS_ABORTED):
            raise ValueError(status)
        self._f.attrs["status"] = status
        self._f.attrs["abort_reason"] = reason if status == STATUS_ABORTED else ""
        self.flush()
        self._f.close()

    def abandon(self) -> None:
        """Close without changing the status (the file stays ``running``)."""
        if self._f.id.valid:
            self._f.close()


class SampleBuffer:
    """Preallocated rows for a batch of trials, filled by the control loop.

    ``data[group]`` is one float64 array ``(batch, capacity, channels)`` in the channel order of
    :mod:`exo_cli.trial.schema` (integer channels are stored exactly as floats and cast when
    written). The loop writes row ``k`` and then sets ``count = k + 1``; rows below ``count``
    are final and may be read by the writer. ``end[b]`` is where trial ``b`` ends (a trial
    stopped early ends before the others). With ``shared=True`` every array, the count
    included, lives in memory that a writer process started with :meth:`shared_parts` sees.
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
        self.counter = np.zeros(1, dtype=np.int64) if counter is None else counter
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
    def shared(self) -> bool:
        return self._raw is not None

    @classmethod
    def allocate(cls, batch: int, capacity: int, groups: Sequence[str], *, shared: bool = False) -> SampleBuffer:
        tables = {"signals": SIGNALS, "truth": TRUTH, "timing": TIMING}
        channels = {g: tables[g] for g in groups}
        shapes = {g: (batch, capacity, len(tables[g])) for g in groups}
        if not shared:
            data = {g: np.zeros(shape) for g, shape in shapes.items()}
            return cls(data=data, channels=channels, capacity=capacity, end=np.full(batch, capacity))
        ctx = mp.get_context("spawn")
        raw: dict[str, Any] = {g: ctx.RawArray("d", int(np.prod(shape))) for g, shape in shapes.items()}
        raw["end"] = ctx.RawArray("q", batch)
        raw["counter"] = ctx.RawArray("q", 1)
        return cls._from_raw(raw, groups, batch, capacity, fill_end=True)

    @classmethod
    def _from_raw(cls, raw: dict[str, Any], groups: Sequence[str], batch: int, capacity: int,
                  fill_end: bool = False) -> SampleBuffer:
        tables = {"signals": SIGNALS, "truth": TRUTH, "timing": TIMING}
        data = {g: np.frombuffer(raw[g], dtype=np.float64).reshape(batch, capacity, len(tables[g])) for g in groups}
        end = np.frombuffer(raw["end"], dtype=np.int64)
        if fill_end:
            end[:] = capacity
        counter = np.frombuffer(raw["counter"], dtype=np.int64)
        return cls(data=data, channels={g: tables[g] for g in groups}, capacity=capacity, end=end,
                   counter=counter, raw=raw)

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
        return {
            g: {ch.name: arr[b, start:stop, i].astype(ch.dtype) for i, ch in enumerate(self.channels[g])}
            for g, arr in self.data.items()
        }

    def column(self, group: str, name: str) -> np.ndarray:
        """A ``(batch, count)`` view of one channel."""
        names = [ch.name for ch in self.channels[group]]
        return self.data[group][:, : self.count, names.index(name)]


class Sink(Protocol):
    """Something fed from the writer's side of the buffer (the LSL outlet): never from the loop.

    :meth:`rows` is called in each drain after trial ``b``'s new rows reached its file, with those
    ``/signals`` rows and the events written with them; :meth:`flushed` after every flush;
    :meth:`close` once, after the last drain, with each trial's (status, reason).
    """

    def rows(
        self, b: int, signals: Mapping[str, np.ndarray], events: Sequence[tuple[float, int, str, str]]
    ) -> None: ...

    def flushed(self) -> None: ...

    def close(self, statuses: Sequence[tuple[str, str]]) -> None: ...


#: (trial time s, LSL clock s) now, or None when there is nothing to record (see exo_cli.stream.clock)
ClockPair = Callable[[], "tuple[float, float] | None"]


class BackgroundWriter:
    """A thread that appends new buffer rows to each trial file and flushes every ``interval_s``.

    Events are queued with :meth:`event` from any thread and written on the next flush. Any error
    in the thread (a full disk, a failed write) is kept in :attr:`error` and the thread stops; the
    control loop checks :attr:`error` every tick and stops the motor when it is set.

    On the rig the loop sleeps most of each tick and the thread writes meanwhile. The simulated
    plant's loop never sleeps, so a thread would get the interpreter lock only in 5 ms slices
    (one per h5py call: a 10 ms drain took 800 ms): there the loop calls :meth:`drain_if_due`
    between ticks instead, and the thread only stands by.
    """

    def __init__(
        self,
        writers: Sequence[TrialWriter],
        buffer: SampleBuffer,
        interval_s: float = 0.1,
        *,
        sinks: Sequence[Sink] = (),
        clock_pair: ClockPair | None = None,
    ) -> None:
        if not 0 < interval_s <= 0.5:
            raise ValueError("the flush interval must be in (0, 0.5] s")
        self.writers = list(writers)
        self.buffer = buffer
        #: fed after each file's rows are appended (a failing sink is dropped, never the file)
        self.sinks: list[Sink] = list(sinks)
        #: the /clock pair to record at every flush
        self.clock_pair = clock_pair
        self.sink_errors: list[str] = []
        self.interval_s = interval_s
        self.error: BaseException | None = None
        self.flushes = 0
        self.last_flush_wall = time.monotonic()
        self._written = [0] * len(self.writers)
        self._events: list[list[tuple[float, int, str, str]]] = [[] for _ in self.writers]
        self._lock = threading.Lock()
        self._drain_lock = threading.Lock()
        #: set by a loop that drains between its ticks (the simulated plant): the thread stands by
        self.inline = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="exo-trial-writer", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def event(self, b: int | None, time_s: float, tick: int, kind: str, message: str) -> None:
        """Queue an event for trial ``b`` (``None``: every trial of the batch)."""
        with self._lock:
            targets = range(len(self.writers)) if b is None else [b]
            for i in targets:
                self._events[i].append((time_s, tick, kind, message))

    def _drain(self) -> None:
        with self._drain_lock:
            with self._lock:
                events = self._events
                self._events = [[] for _ in self.writers]
            pair = self.clock_pair() if self.clock_pair is not None else None
            for b, w in enumerate(self.writers):
                stop = self.buffer.stop_at(b)
                block = None
                if stop > self._written[b]:
                    block = self.buffer.rows(b, self._written[b], stop)
                    w.append(block)
                    self._written[b] = stop
                w.add_events(events[b])
                if pair is not None:
                    w.add_clock(*pair)
                w.flush()
                if block is not None or events[b]:
                    self._feed("rows", b, block["signals"] if block is not None else {}, events[b])
            self._feed("flushed")
            self.flushes += 1
            self.last_flush_wall = time.monotonic()

    def _feed(self, method: str, *args: Any) -> None:
        """Call ``method`` of every sink; one that fails is dropped with a note (the files go on)."""
        for sink in list(self.sinks):
            try:
                getattr(sink, method)(*args)
            except Exception as err:
                self.sinks.remove(sink)
                note = f"{type(sink).__name__} stopped: {err}"
                self.sink_errors.append(note)
                n = self.buffer.count
                t = float(self.buffer.data["signals"][0, n - 1, 0]) if n else 0.0
                self.event(None, t, n, "stream", note[:200])  # written with the next flush

    def due(self) -> bool:
        return time.monotonic() - self.last_flush_wall >= self.interval_s

    def set_group_attrs(self, b: int, group: str, attrs: Mapping[str, Any]) -> None:
        """Attributes of a group of trial ``b`` (after the loop: the tare, the timing summary)."""
        with self._drain_lock:
            self.writers[b].set_group_attrs(group, attrs)

    def drain_if_due(self) -> None:
        """Write and flush now if a flush is due (the caller's thread, between two ticks)."""
        if self.error is None and self.due() and not self._drain_lock.locked():
            try:
                self._drain()
            except Exception as err:  # reported to the control loop, which stops the motor
                self.error = err

    def _run(self) -> None:
        try:
            while not self._stop.wait(self.interval_s / 2):
                if self.due() and not self.inline:
                    self._drain()
        except BaseException as err:
            self.error = err

    def finish(self, statuses: Sequence[tuple[str, str]]) -> None:
        """Stop the thread, write what is left, set each file's status and close it."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        if self.error is None:
            self._drain()
        self._feed("close", statuses)
        for w, (status, reason) in zip(self.writers, statuses, strict=True):
            w.close(status, reason)

    def abandon(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        self._feed("close", [(STATUS_ABORTED, "the files were abandoned")] * len(self.writers))
        for w in self.writers:
            w.abandon()


def write_trial_file(
    path: str | Path,
    attrs: Mapping[str, Any],
    signals: Mapping[str, np.ndarray],
    *,
    truth: Mapping[str, np.ndarray] | None = None,
    timing: Mapping[str, np.ndarray] | None = None,
    events: Sequence[tuple[float, int, str, str]] = (),
    status: str = STATUS_COMPLETE,
    reason: str = "",
    overwrite: bool = False,
) -> Path:
    """Write a whole trial at once (tests, converters, synthetic data). Same layout as the loop's."""
    w = TrialWriter(path, attrs, truth=truth is not None, timing=timing is not None, overwrite=overwrite)
    n = len(signals["time"])
    # channels added after design/trial-format.md's minimum may be missing: -1 (integers) or
    # NaN (floats) is "unknown"
    full = {
        ch.name: signals[ch.name]
        if ch.name in signals
        else np.full(n, -1 if np.issubdtype(ch.dtype, np.integer) else np.nan, dtype=ch.dtype)
        for ch in SIGNALS
        if ch.name in signals or ch.name not in REQUIRED_SIGNALS
    }
    blocks: dict[str, Mapping[str, np.ndarray]] = {"signals": {**signals, **full}}
    if truth is not None:
        blocks["truth"] = truth
    if timing is not None:
        blocks["timing"] = timing
    w.append(blocks)
    w.add_events(events)
    if status == STATUS_RUNNING:
        w.flush()
        w.abandon()
    else:
        w.close(status, reason)
    return w.path
