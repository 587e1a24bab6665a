"""The writer thread (:class:`BackgroundWriter`): it appends the buffer's new rows to every
trial file, flushes at a fixed wall-time interval, feeds the sinks (:class:`Sink`: the LSL
outlet) and, after a failed write, salvages every file. The rig's writer process
(:mod:`exo_cli.trial.writer_process`) runs one in a child process.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from exo_cli.trial.buffer import SampleBuffer
from exo_cli.trial.full_disk import Ballast, _writer_error
from exo_cli.trial.schema import STATUS_ABORTED

if TYPE_CHECKING:
    from exo_cli.trial.writer import TrialWriter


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
        #: external streams recorded into the files (exo_cli.stream.record.StreamRecorder):
        #: collected at each drain, written into each file before its flush
        self.recorders: list[Any] = []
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
            for rec in self.recorders:  # first: a stream-lost event goes into this drain
                rec.collect()
            with self._lock:
                events = self._events
                self._events = [[] for _ in self.writers]
            pair = self.clock_pair() if self.clock_pair is not None else None
            recorded = self.buffer.count  # every trial is final up to here (or ended before)
            taken = 0  # the files that have this drain's events (a failed flush keeps them in memory)
            try:
                for b, w in enumerate(self.writers):
                    stop = min(recorded, int(self.buffer.end[b]))
                    block = None
                    if stop > self._written[b]:
                        # as stored (rounded to the precision): the sinks see the file's values
                        block = w.append(self.buffer.rows(b, self._written[b], stop))
                        self._written[b] = stop
                    w.add_events(events[b])
                    taken = b + 1
                    if pair is not None:
                        w.add_clock(*pair)
                    for rec in self.recorders:
                        rec.write(b, w._f, w.room.ensure)
                    w.flush()
                    if block or events[b]:
                        self._feed("rows", b, block["signals"] if block else {}, events[b])
            except BaseException:
                with self._lock:  # the events no file took go back to the queue, for salvage()
                    for i in range(taken, len(self.writers)):
                        self._events[i][:0] = events[i]
                raise
            for rec in self.recorders:
                rec.written()
            self._feed("flushed")
            # every file holds its rows below `recorded`: the loop may reuse their slots
            self.buffer.consumed = recorded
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

    def event_now(self, kind: str, message: str) -> None:
        """Queue an event for every trial at the time of the last recorded row (a recorder's
        stream-lost, from the writer's side)."""
        n = self.buffer.count
        self.event(None, self.buffer.time_at(0, n - 1), n, kind, message[:200])

    def due(self) -> bool:
        return time.monotonic() - self.last_flush_wall >= self.interval_s

    def set_group_attrs(self, b: int, group: str, attrs: Mapping[str, Any]) -> None:
        """Attributes of a group of trial ``b`` (after the loop: the tare, the timing summary)."""
        with self._drain_lock:
            self.writers[b].set_group_attrs(group, attrs)

    def drain_if_due(self) -> None:
        """Write and flush now if a flush is due (the caller's thread, between two ticks)."""
        if self.error is None and self.due() and not self._drain_lock.locked():
            self.drain_now()

    def drain_now(self) -> None:
        """Write and flush now (the simulated plant's loop, when the ring is full)."""
        if self.error is None:
            try:
                self._drain()
            except Exception as err:  # reported to the control loop, which stops the motor
                self.error = _writer_error(err)

    def make_room(self, row: int, timeout_s: float) -> bool:
        """For a loop that is not real time: write until ``row`` fits in the ring. False if the
        writer has failed."""
        if self.inline:
            self.drain_now()
        else:
            deadline = time.monotonic() + timeout_s
            while self.buffer.room() <= row and self.error is None and time.monotonic() < deadline:
                time.sleep(0.001)
        return self.error is None and self.buffer.room() > row

    def _run(self) -> None:
        try:
            while not self._stop.wait(self.interval_s / 2):
                if self.due() and not self.inline:
                    self._drain()
        except BaseException as err:
            self.error = _writer_error(err)

    def finish(self, statuses: Sequence[tuple[str, str]]) -> None:
        """Stop the thread, write what is left, set each file's status and close it."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        if self.error is None:
            if self.recorders:  # the samples stamped up to the trial's end, then the last drain
                stop = self.buffer.stop_at(0)
                end = self.buffer.time_at(0, stop - 1) if stop else None
                for rec in self.recorders:
                    rec.finish(end)
            self._drain()
        self._close_recorders()
        self._feed("close", statuses)
        self.close_files(statuses)

    def close_files(self, statuses: Sequence[tuple[str, str]]) -> None:
        """Close every file with its status, then compress each (a kill during the compression of
        one leaves none of them ``running``). A file already closed is skipped, so after a close
        that failed (a full disk) this can be called again once there is room."""
        pairs = list(zip(self.writers, statuses, strict=True))
        workers = min(len(pairs), os.cpu_count() or 1)
        if workers > 1:
            # side by side: what a close computes (the simulated EMG, its compression) leaves
            # the interpreter lock to the others; h5py itself takes one file at a time
            with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="exo-close") as pool:
                done = [pool.submit(w.close, status, reason, compress=False) for w, (status, reason) in pairs]
            errors = [e for e in (f.exception() for f in done) if e is not None]
            if errors:
                raise errors[0]
        else:
            for w, (status, reason) in pairs:
                w.close(status, reason, compress=False)
        for w in self.writers:
            w._compress()

    def _close_recorders(self) -> None:
        for rec in self.recorders:
            with contextlib.suppress(Exception):
                rec.close()
        self.recorders = []

    def salvage(self, reason: str, ballast: Ballast | None = None) -> list[str]:
        """After a failed write: free the reserve, and close every file ``aborted`` with the rows
        of its last good flush and the queued events (:meth:`TrialWriter.salvage`). Returns the
        problems: files that could not be closed (left as the failed write left them), or that
        lost samples of their last flush (:meth:`TrialWriter.repair`)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        if ballast is not None:
            ballast.release()
        self._close_recorders()
        with self._lock:
            events = self._events
            self._events = [[] for _ in self.writers]
        broken = []
        for b, w in enumerate(self.writers):
            # the events of the failed flush too (it may have lost them); repair() starts from
            # what the last good flush wrote (salvage() may flush the events, then fail)
            queued = [*w.unflushed_events(), *events[b]]
            tails = w.tails.copy()
            try:
                w.salvage(queued, reason)
            except Exception:
                try:
                    from exo_cli.trial.writer import TrialWriter  # it imports this module

                    kept = TrialWriter.repair(w.path, queued, reason, w.flushed_rows, tails)
                    if kept < w.flushed_rows:
                        broken.append(f"{w.path} kept {kept} of the {w.flushed_rows} samples of its last flush")
                except Exception as err:
                    why = str(err).splitlines()[0] if str(err) else type(err).__name__
                    broken.append(f"{w.path} could not be closed ({why})")
        return broken

    def abandon(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        self._close_recorders()
        self._feed("close", [(STATUS_ABORTED, "the files were abandoned")] * len(self.writers))
        for w in self.writers:
            w.abandon()
