"""Write ``exo-trial/1`` files incrementally and crash-safely.

Design (``design/engineering-notes.md``): h5py is never called from the control loop. The loop
fills preallocated numpy arrays (:class:`SampleBuffer`) and bumps a row count; a writer thread
(:class:`BackgroundWriter`) appends the new rows to every file and flushes at a fixed wall-time
interval (0.1 s by default, at most 0.5 s), so a killed process loses at most one interval. Files
use HDF5's earliest file format: every tool reads it (Debian's HDF5 1.10 ``h5dump`` included),
and unlike the 1.10 format's superblock it has no "open for writing" flag that would lock a
crashed file against readers until ``h5clear``.

The code is split by concern; this module holds one trial file open for appending
(:class:`TrialWriter`, with its salvage and repair after a full disk), :func:`compress_file` and
:func:`write_trial_file`, and re-exports what the others hold, so that every name imported from
``exo_cli.trial.writer`` still is: :mod:`~exo_cli.trial.layout` (storage, filters, rounding),
:mod:`~exo_cli.trial.buffer` (the ring the loop fills), :mod:`~exo_cli.trial.background` (the
writer thread), :mod:`~exo_cli.trial.full_disk` (what keeps a file whole when the disk fills) and
:mod:`~exo_cli.trial.compress` (the verified compressed copy). :func:`compress_file` stays here,
with the copy's helpers imported by name, because tests replace those helpers in this module.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from exo_cli.errors import OutputExistsError
from exo_cli.trial.background import BackgroundWriter, ClockPair, Sink
from exo_cli.trial.buffer import SampleBuffer
from exo_cli.trial.chunks import ChunkAppender
from exo_cli.trial.compress import (
    _COPY_CHUNKS,
    _NO_CACHE,
    COPY_ROOM_BYTES,
    COPY_ROOM_FRACTION,
    _check_copy,
    _check_group,
    _compressed_already,
    _copy_attrs,
    _copy_group,
    _mb,
    _write_compressed,
    copy_room,
)
from exo_cli.trial.full_disk import (
    DISK_FULL,
    Ballast,
    DiskFullError,
    FileRoom,
    FlushedTail,
    _allocated_rows,
    _event_tuples,
    _libc_fallocate,
    _rewrite_tail,
    _writer_error,
    is_disk_full,
)
from exo_cli.trial.layout import (
    _KIND_BYTES,
    _MESSAGE_BYTES,
    AS_WRITTEN,
    CHUNK_ROWS,
    LIBVER,
    RING_ROWS,
    RUNNING_FILTERS,
    STORAGE,
    UNCOMPRESSED,
    Storage,
    _cache,
    _force_close,
    _same,
    _small_metadata_cache,
    as_stored,
    index_now,
    quantize,
    stored_event,
    written_storage,
)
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

#: every name this module held before the split (other modules and tests import them from here)
__all__ = [
    "AS_WRITTEN",
    "CHUNK_ROWS",
    "COPY_ROOM_BYTES",
    "COPY_ROOM_FRACTION",
    "DISK_FULL",
    "LIBVER",
    "RING_ROWS",
    "RUNNING_FILTERS",
    "STORAGE",
    "UNCOMPRESSED",
    "_COPY_CHUNKS",
    "_KIND_BYTES",
    "_MESSAGE_BYTES",
    "_NO_CACHE",
    "BackgroundWriter",
    "Ballast",
    "ClockPair",
    "DiskFullError",
    "FileRoom",
    "FlushedTail",
    "SampleBuffer",
    "Sink",
    "Storage",
    "TrialWriter",
    "_allocated_rows",
    "_cache",
    "_check_copy",
    "_check_group",
    "_compressed_already",
    "_copy_attrs",
    "_copy_group",
    "_event_tuples",
    "_force_close",
    "_libc_fallocate",
    "_mb",
    "_publish",
    "_rewrite_tail",
    "_same",
    "_small_metadata_cache",
    "_write_compressed",
    "_writer_error",
    "as_stored",
    "compress_file",
    "copy_room",
    "is_disk_full",
    "quantize",
    "stored_event",
    "write_trial_file",
    "written_storage",
]


def _publish(part: Path, path: Path) -> None:
    """Give the flushed file ``part`` its name ``path``, never replacing a file of that name."""
    try:
        os.link(part, path)  # fails if ``path`` exists
    except FileExistsError:
        raise OutputExistsError(f"{path}: the file exists; use --force to overwrite it.") from None
    except OSError:  # a file system without hard links
        if path.exists():
            raise OutputExistsError(f"{path}: the file exists; use --force to overwrite it.") from None
        os.rename(part, path)
        return
    part.unlink()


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
        storage: Storage = STORAGE,
    ) -> None:
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise OutputExistsError(f"{self.path}: the file exists; use --force to overwrite it.")
        if overwrite and self.path.exists():
            self.path.unlink()
        self.fsync = fsync
        # built under a hidden name and given its own name once flushed: a trial file that
        # exists always opens (a kill inside the first flush left a 96-byte file)
        part = self.path.with_name(f".{self.path.name}.{os.getpid()}.part")
        self._f = h5py.File(part, "w", libver=LIBVER, **_cache(storage))
        _small_metadata_cache(self._f)
        self.room = FileRoom(part)
        try:
            self._build(attrs, truth, timing, storage)
            _publish(part, self.path)
        except BaseException:
            self.abandon()
            part.unlink(missing_ok=True)
            raise

    def _build(self, attrs: Mapping[str, Any], truth: bool, timing: bool, storage: Storage) -> None:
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
        #: the sampled datasets' appenders when whole chunks are compressed as written
        self._chunks: dict[str, ChunkAppender] = {}
        filters = storage.filters() if storage.as_written else {}
        for gname, channels in self._groups:
            grp = self._f.create_group(gname)
            for ch in channels:
                exact = ch if gname != "timing" else Channel(ch.name, ch.dtype, ch.unit, ch.description)
                ds = grp.create_dataset(
                    ch.name,
                    shape=(0,),
                    maxshape=(None,),
                    dtype=ch.dtype,
                    chunks=(storage.chunk_rows,),
                    **filters,
                )
                index_now(ds)
                if storage.as_written:
                    self._chunks[f"{gname}/{ch.name}"] = ChunkAppender(ds, storage.deflate_level)
                ds.attrs["unit"] = ch.unit
                ds.attrs["description"] = ch.description
                if storage.compress and exact.precision is not None:
                    ds.attrs["precision"] = float(exact.precision)
                ds.attrs["filters"] = storage.describe(exact)
                self._ds[f"{gname}/{ch.name}"] = ds
        ev = self._f.create_dataset("events", shape=(0,), maxshape=(None,), dtype=EVENT_DTYPE, chunks=(64,))
        index_now(ev)
        ev.attrs["description"] = "what the operator should know: stops, dropouts, faults"
        ev.attrs["time_unit"] = "s"
        self._events = ev
        self.storage = storage
        #: what closing the file said (a file kept uncompressed), one line each
        self.notes: list[str] = []
        #: called with the open file after its last rows and before its status is set, in the
        #: writer's thread (the simulated subject's EMG, exo_cli.emg.sim_stream); its failure is a note
        self.before_close: Callable[[h5py.File], None] | None = None
        self.rows = 0
        #: rows in the file at its last successful flush (what a failed write falls back to)
        self.flushed_rows = 0
        self.tails = FlushedTail()
        for key, ds in self._tracked().items():
            self.tails.start(key, ds)
        self._layout: tuple[int, int] | None = None
        self.flush()

    @classmethod
    def reopen(cls, path: str | Path, *, fsync: bool = False) -> TrialWriter:
        """Open a ``running`` file this class created, to append to it (a writer process takes
        over a file the control process created and :meth:`detach`-ed)."""
        self = cls.__new__(cls)
        self.path = Path(path)
        self.fsync = fsync
        self._f = h5py.File(self.path, "r+", libver=LIBVER, **_cache(STORAGE))
        _small_metadata_cache(self._f)
        self.room = FileRoom(self.path)
        if self._f.attrs.get("status") != STATUS_RUNNING:
            self._f.close()
            self.room.close()
            raise ValueError(f"{self.path}: not a trial being written")
        tables = {"signals": SIGNALS, "truth": TRUTH, "timing": TIMING}
        self._groups = [
            (g, chans) for g, chans in tables.items() if g in self._f and all(ch.name in self._f[g] for ch in chans)
        ]
        self._ds = {f"{g}/{ch.name}": self._f[g][ch.name] for g, chans in self._groups for ch in chans}
        self.storage = written_storage(self._f)
        if self.storage.as_written:  # its last chunk's rows were in the other process's memory
            self._f.close()
            self.room.close()
            raise ValueError(f"{self.path}: compressed as written; only the process that wrote it can append")
        self._chunks = {}
        self.notes = []
        self._events = self._f["events"]
        # a writer killed inside an append leaves some datasets longer: keep the rows all have
        self.rows = min(int(ds.shape[0]) for ds in self._ds.values())
        for ds in self._ds.values():
            if ds.shape[0] != self.rows:
                ds.resize((self.rows,))
        self.flushed_rows = self.rows
        self.tails = FlushedTail()
        for key, ds in self._tracked().items():
            self.tails.start(key, ds)
        self._layout = None
        return self

    def _tracked(self) -> dict[str, h5py.Dataset]:
        """The datasets that grow while the trial runs: samples, events, ``/clock``."""
        out = {**self._ds, "events": self._events}
        if "clock" in self._f:
            out.update({f"clock/{k}": ds for k, ds in self._f["clock"].items() if isinstance(ds, h5py.Dataset)})
        return out

    def detach(self) -> None:
        """Flush and close, leaving the file ``running`` for :meth:`reopen` in another process."""
        if self._chunks:
            raise ValueError(f"{self.path}: compressed as written; it cannot be handed to another process")
        if self._f.id.valid:
            self.flush()
            self._f.close()
        self.room.release()

    @property
    def group_names(self) -> list[str]:
        return [g for g, _ in self._groups]

    def append(self, blocks: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, dict[str, np.ndarray]]:
        """Append equal-length blocks: ``{"signals": {"time": arr, ...}, "truth": {...}}``.
        Returns the blocks as stored (rounded to each channel's precision; empty if no rows).
        A ``signals`` block without ``force_ref_law`` (written by code that predates it: an
        import, a test) gets it as NaN, "unknown" (trial-format.md: readers treat it as absent)."""
        sig = blocks.get("signals")
        if sig is not None and "force_ref_law" not in sig and "time" in sig:
            blocks = {**blocks, "signals": {**sig, "force_ref_law": np.full(len(sig["time"]), np.nan)}}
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
            return {}
        chunk, row_bytes = self._chunk_layout()
        # the room the new rows' chunks take, set aside before HDF5 writes any of them (a
        # compressed chunk is at most its raw size, zlib's few bytes of framing apart)
        chunks_now, chunks_after = -(-self.rows // chunk), -(-(self.rows + n) // chunk)  # ceil division
        self.room.ensure((chunks_after - chunks_now) * chunk * row_bytes)
        stored = as_stored({g: blocks[g] for g, _ in self._groups}, self.storage)
        for gname, channels in self._groups:
            block = stored[gname]
            for ch in channels:
                key = f"{gname}/{ch.name}"
                values: np.ndarray = np.asarray(block[ch.name], dtype=ch.dtype)
                app = self._chunks.get(key)
                if app is not None:  # whole chunks only: the file's rows stay a multiple of chunk
                    written = app.append(values)
                    self.tails.appended(key, app.file_rows, chunk, written)
                    continue
                ds = self._ds[key]
                ds.resize((self.rows + n,))
                ds[self.rows :] = values
                self.tails.appended(key, self.rows + n, chunk, values)
        self.rows += n
        return stored

    def _chunk_layout(self) -> tuple[int, int]:
        """Chunk rows, and bytes per row of all sampled datasets (looked up once: h5py takes 20 us
        a look-up)."""
        if self._layout is None:
            first = next(iter(self._ds.values()))
            self._layout = (int(first.chunks[0]), sum(ds.dtype.itemsize for ds in self._ds.values()))
        return self._layout

    def _file_rows(self) -> int:
        """Rows of every sampled dataset in the file (fewer than :attr:`rows` by the pending
        rows of a file compressed as written)."""
        return min(app.file_rows for app in self._chunks.values()) if self._chunks else self.rows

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
        self.tails.appended("events", n0 + len(rows), int(self._events.chunks[0]), rows)

    def add_clock(self, trial_time_s: float, lsl_time_s: float) -> None:
        """Append one pair to ``/clock``: the LSL clock (``pylsl.local_clock()``, s) at trial time
        ``trial_time_s``, so that an XDF recording can be put on the trial's time base."""
        grp = self._f.require_group("clock")
        if "trial_time" not in grp:
            grp.attrs["description"] = "LSL clock (pylsl.local_clock) against trial time, at the start and every flush"
            for name, text in (("trial_time", "trial time, as /signals/time"), ("lsl_time", "the LSL clock then")):
                ds = grp.create_dataset(name, shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(256,))
                index_now(ds)
                ds.attrs["unit"] = "s"
                ds.attrs["description"] = text
        n0 = grp["trial_time"].shape[0]
        for name, value in (("trial_time", trial_time_s), ("lsl_time", lsl_time_s)):
            grp[name].resize((n0 + 1,))
            grp[name][n0] = value
            self.tails.appended(f"clock/{name}", n0 + 1, int(grp[name].chunks[0]), np.array([value]))

    def event_rows(self) -> list[tuple[float, int, str, str]]:
        """The events written so far, as :meth:`add_events` takes them (truncated as stored)."""
        return _event_tuples(self._events[()]) if self._events.shape[0] else []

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
        self.flushed_rows = self._file_rows()
        self.tails.commit()

    def unflushed_events(self) -> list[tuple[float, int, str, str]]:
        """The events written since the last successful flush (a failed one may have lost them)."""
        rows = self.tails.pending("events")
        return [] if rows is None else _event_tuples(rows)

    def salvage(self, events: Sequence[tuple[float, int, str, str]], reason: str) -> None:
        """After a failed write (a full disk, the reserve released): cut every dataset back to
        the rows of the last flush that succeeded, rewrite its last chunk's rows from memory
        (:class:`FlushedTail`: the failed flush may have dropped that chunk), add ``events``,
        close the file ``aborted`` with ``reason``. What a failed flush left half-written past
        that point is dropped, so the file is whole. Raises if even that cannot be written, or
        the closed file does not read back those rows; the file is then closed as it is (see
        :meth:`abandon`) for :meth:`repair`."""
        if not self._f.id.valid:
            return
        self.tails.discard()
        try:
            for key, ds in self._tracked().items():
                if not _rewrite_tail(ds, self.tails.start_row(key), self.tails.tail_of(key, ds.dtype)):
                    raise OSError(f"{self.path}: /{key} cannot be cut back to its last flush")
            for app in self._chunks.values():
                app.cut(self.flushed_rows)
            self.rows = self.flushed_rows
            self.add_events(events)
            self._f.attrs["status"] = STATUS_ABORTED
            self._f.attrs["abort_reason"] = reason
            self.flush()
        finally:
            self.abandon()
        # a chunk that the failed flush dropped from HDF5's cache never reaches the file, and
        # reads back as zeros: check that every chunk below the rows kept is there, and that the
        # last one holds what the last good flush wrote
        with h5py.File(self.path, "r", libver=LIBVER) as f:
            dsets = [f[g][k] for g in ("signals", "truth", "timing") if g in f for k in f[g]]
            whole = min([self.flushed_rows, *(_allocated_rows(ds) for ds in dsets)])
            for ds in dsets:
                key = ds.name.lstrip("/")
                i0 = self.tails.start_row(key)
                if int(ds.shape[0]) != self.flushed_rows or not _same(ds[i0:], self.tails.tail_of(key, ds.dtype)):
                    whole = min(whole, i0)
        if whole < self.flushed_rows:
            raise OSError(f"{self.path}: chunks below row {self.flushed_rows} are missing")
        self._compress()

    @staticmethod
    def repair(
        path: Path,
        events: Sequence[tuple[float, int, str, str]],
        reason: str,
        flushed_rows: int,
        tails: FlushedTail | None = None,
    ) -> int:
        """The last resort after a failed write that :meth:`salvage` could not close: reopen the
        file and cut every dataset back to the complete chunks of the last good flush that all of
        them hold and read back (a failed flush can leave a chunk allocated but unwritten, or drop
        it from the chunk index), rewrite the rows of the last good flush after them from
        ``tails`` (what the writer kept in memory), add ``events`` and close it ``aborted``,
        saying so if that is fewer than ``flushed_rows`` (the rows of the last flush that
        succeeded). Returns the rows kept."""
        with h5py.File(path, "r+", libver=LIBVER) as f:
            dsets = [f[g][k] for g in ("signals", "truth", "timing") if g in f for k in f[g]]
            chunk = max(1, min(int(ds.chunks[0]) if ds.chunks else 1 for ds in dsets))
            # the chunk that was partly filled at the last good flush was rewritten by the
            # failed one: what the file holds there now cannot be trusted; the complete chunks
            # before it were not touched
            n = min(min(int(ds.shape[0]) for ds in dsets), (flushed_rows // chunk) * chunk)
            n = min([n, *(_allocated_rows(ds) for ds in dsets)])
            while True:
                try:
                    for ds in dsets:
                        if ds.shape[0] != n:
                            ds.resize((n,))
                        ds[max(0, n - chunk) : n]  # the tail reads back
                    break
                except Exception:
                    if n == 0:
                        raise
                    n = ((n - 1) // chunk) * chunk  # the chunk boundary before
            keys = {ds.name.lstrip("/"): ds for ds in dsets}
            if tails is not None and all(
                tails.flushed.get(k) == flushed_rows and tails.start_row(k) == n for k in keys
            ):
                ok = True
                for k, ds in keys.items():
                    ok = _rewrite_tail(ds, n, tails.tail_of(k, ds.dtype)) and ok
                if ok:
                    n = flushed_rows
                else:
                    for ds in dsets:
                        ds.resize((n,))
            ev = f["events"]
            if tails is not None:  # the events and /clock rows of the last good flush, as it wrote them
                for key in [k for k in tails.flushed if k == "events" or k.startswith("clock/")]:
                    ds = f.get(key)
                    i0 = tails.start_row(key)
                    if isinstance(ds, h5py.Dataset) and _allocated_rows(ds) >= i0:
                        _rewrite_tail(ds, i0, tails.tail_of(key, ds.dtype))
            have = set(_event_tuples(ev[()])) if ev.shape[0] else set()
            events = [e for e in events if stored_event(e) not in have]  # salvage() may have written them
            rows = np.array(
                [(t, k, kd.encode()[:_KIND_BYTES], m.encode()[:_MESSAGE_BYTES]) for t, k, kd, m in events],
                dtype=EVENT_DTYPE,
            )
            if rows.size:
                n0 = ev.shape[0]
                ev.resize((n0 + rows.size,))
                ev[n0:] = rows
            if n < flushed_rows:
                reason = f"{reason} ({flushed_rows - n} samples of it lost: a chunk of it was not written)"
            f.attrs["status"] = STATUS_ABORTED
            f.attrs["abort_reason"] = reason
            f.attrs["last_flush_unix_s"] = time.time()
            storage = written_storage(f)
        if storage.compress and not storage.as_written:
            compress_file(path, storage)
        return n

    def close(self, status: str, reason: str = "", *, compress: bool = True) -> None:
        """Set the final status (``complete`` or ``aborted``) and close the file; then (unless not
        ``compress``: call :meth:`compress` later) replace it by its compressed copy."""
        if not self._f.id.valid:
            return
        if status not in (STATUS_COMPLETE, STATUS_ABORTED):
            raise ValueError(status)
        if self._chunks:  # the last, partly filled chunks (room for them, then each written once)
            chunk, row_bytes = self._chunk_layout()
            self.room.ensure(chunk * row_bytes)
            for app in self._chunks.values():
                app.finish()
        hook = getattr(self, "before_close", None)  # a reopened writer has none
        if hook is not None:
            self.flush()  # every row in the file before the hook reads it
            try:
                hook(self._f)
            except Exception as err:  # what the hook adds is never worth the trial's rows
                why = str(err).splitlines()[0] if str(err) else type(err).__name__
                note = f"{self.path}: {why}"
                print(f"note: {note}", file=sys.stderr)
                self.notes.append(note)
        self._f.attrs["status"] = status
        self._f.attrs["abort_reason"] = reason if status == STATUS_ABORTED else ""
        self.flush()
        self._f.close()
        self.room.release()
        if compress:
            self._compress()

    def _compress(self) -> None:
        """The closed file replaced by its compressed copy (:func:`compress_file`), if its storage
        compresses; a note in :attr:`notes` if it stays uncompressed."""
        if self.storage.compress and not self.storage.as_written:
            note = compress_file(self.path, self.storage, fsync=self.fsync)
            if note:
                self.notes.append(note)

    def abandon(self) -> None:
        """Close without changing the status (the file stays ``running``). After a failed write
        HDF5 may refuse to close (its cache still holds what it could not write): the datasets
        are then released first and the file closed by force, so that nothing is left for the
        garbage collector to finalise at exit (which crashed the interpreter)."""
        if not self._f.id.valid:
            self.room.release()
            return
        try:
            self._f.close()
        except Exception:
            _force_close(self._f)
        finally:
            self._ds = {}
            self.room.release()


def compress_file(path: str | Path, storage: Storage = STORAGE, *, fsync: bool = False) -> str | None:
    """Replace the closed trial file ``path`` by a copy whose chunked datasets are compressed
    (``storage``'s filters, the same chunks), with everything else as it was: groups, attributes,
    events, ``/clock``. The copy is written beside it chunk by chunk (memory stays bounded), read
    back and compared with the original sample for sample, and only then put in its place
    (``os.replace`` in the same folder: a reader sees the whole old file or the whole new one).

    A file whose chunked datasets all have ``storage``'s filters already is left as it is (the
    copy would be the same file). Returns None when done; otherwise the file is left as it was
    (uncompressed, complete and valid) and the one-line reason is returned and printed to
    stderr: a disk without room for the copy, or any other failure of the copy, never fails the
    trial."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.z.part")
    try:
        if _compressed_already(path, storage):
            return None
        inode = path.stat().st_ino
        # HDF5 that runs out of room while writing can crash the interpreter: do not start
        # a copy that may not fit
        if shutil.disk_usage(path.parent).free < copy_room(path.stat().st_size):
            raise DiskFullError()
        _write_compressed(path, tmp, storage)
        _check_copy(path, tmp)
        if fsync:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        if path.stat().st_ino != inode:
            raise OSError("the file was replaced while it was being compressed")
        os.replace(tmp, path)
        return None
    except Exception as err:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if is_disk_full(err):
            note = f"{path}: kept uncompressed ({_mb(path)}): the disk has no room for its compressed copy"
        else:
            why = str(err).splitlines()[0] if str(err) else type(err).__name__
            note = f"{path}: kept uncompressed ({_mb(path)}): compressing it failed ({why})"
        print(f"note: {note}", file=sys.stderr)
        return note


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
    storage: Storage = AS_WRITTEN,
) -> Path:
    """Write a whole trial at once (tests, converters, synthetic data): compressed as written by
    default (the layout of the simulated plant's files; no copy at close). A file left
    ``running`` (what a writer that died after its last flush leaves) gets the uncompressed
    running layout, every row on file, which :meth:`TrialWriter.reopen` can append to."""
    if status == STATUS_RUNNING and storage.as_written:
        storage = STORAGE
    w = TrialWriter(
        path, attrs, truth=truth is not None, timing=timing is not None, overwrite=overwrite, storage=storage
    )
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
        # /timing/prefetch came after period, compute and lateness: a block without it is NaN there
        blocks["timing"] = {"prefetch": np.full(n, np.nan), **timing}
    w.append(blocks)
    w.add_events(events)
    if status == STATUS_RUNNING:
        w.flush()
        w.abandon()
    else:
        w.close(status, reason)
    return w.path
