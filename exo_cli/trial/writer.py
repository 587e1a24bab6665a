"""Write ``exo-trial/1`` files incrementally and crash-safely.

Design (``design/engineering-notes.md``): h5py is never called from the control loop. The loop
fills preallocated numpy arrays (:class:`SampleBuffer`) and bumps a row count; a writer thread
(:class:`BackgroundWriter`) appends the new rows to every file and flushes at a fixed wall-time
interval (0.1 s by default, at most 0.5 s), so a killed process loses at most one interval. Files
use HDF5's earliest file format: every tool reads it (Debian's HDF5 1.10 ``h5dump`` included),
and unlike the 1.10 format's superblock it has no "open for writing" flag that would lock a
crashed file against readers until ``h5clear``.

The buffer is a ring (:class:`SampleBuffer`): row ``k`` lives in slot ``k % capacity``, so an
hour or a day takes the memory of ``capacity`` rows. The writer publishes how many rows it has
flushed (``consumed``); the loop never writes a slot whose row is not yet in the file.

Storage (design/trial-format.md "Storage", :data:`STORAGE`): chunks of :data:`CHUNK_ROWS` rows.
While the trial runs the chunks are NOT compressed: a flush rewrites each dataset's last, partly
filled chunk, and an uncompressed chunk keeps its size and its place in the file, so whatever
moment a kill -9 comes, the last durable metadata points every chunk at its own bytes. (A
compressed chunk that changes size moves, its old room is freed and HDF5 may give it to another
dataset's chunk within the same flush: a kill there left a tail chunk that failed to decompress,
or decompressed silently into another dataset's values; engineering-notes.md measured the
uncompressed layout safe, and ``benchmarks/kill_trials.py`` now compares every sample of every
killed file with a run that was not killed.) When the file closes (:meth:`TrialWriter.close`,
:meth:`TrialWriter.salvage` and :meth:`TrialWriter.repair` after a full disk: the simulated
plant's writer thread and the rig's writer process both close through them),
:func:`compress_file` writes a copy with shuffle + deflate (filters every HDF5 build ships), the
same chunks and everything else as it was, chunk by chunk, compares it with the original and
swaps it in with ``os.replace``; a disk without room for the copy keeps the uncompressed file
(complete and valid) with a one-line note. The channels with a ``precision`` are rounded to
multiples of it as they are written (:func:`as_stored`: a power of two, so the float64 keeps only
its significant bits and compresses; HDF5's scale-offset filter would do the same rounding, but
it turns a NaN into a number, and a NaN from a failed sensor is what the file must show), so the
running file and the closed one hold the same values; ``time``, the integer channels and
``/timing`` exactly. The chunk cache is a few chunks per dataset and evicts written chunks first
(HDF5 2.0's default, up to 8 MiB per dataset, grew with the trial: 550 MB for an hour).

A full disk (``tests/run/test_full_disk.py``): an HDF5 flush that fails half-way leaves the chunk
index broken, and the salvaged file lacked the partly filled chunk of its last good flush (2 to
1002 samples lost in 9 of 9 full-disk runs); with that chunk kept in memory and rewritten, whole
chunks before it were still lost (1056 to 1984 samples in 7 of 15 runs). So HDF5 never meets the
full disk: before each append the
writer sets aside inside the file, past its end, the room the new chunks and the flush's metadata
take (:class:`FileRoom`), and a disk without that room fails there, before anything of the drain
is written. The rows of the last good flush's partly filled chunks are also kept in memory
(:class:`FlushedTail`) and rewritten by the salvage, for a file system without ``fallocate``.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import functools
import math
import multiprocessing as mp
import os
import shutil
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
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

CHUNK_ROWS = 1024
#: rows of the ring buffer of ``exo run-trial``: 32.8 s at 1 kHz, far more than the writer's
#: flush interval (0.1 s) and its liveness timeout (1 s), so only a writer that has stopped
#: writing for half a minute fills it (the loop then stops the motor)
RING_ROWS = 32768
_KIND_BYTES = EVENT_DTYPE["kind"].itemsize
_MESSAGE_BYTES = EVENT_DTYPE["message"].itemsize


def stored_event(event: tuple[float, int, str, str]) -> tuple[float, int, str, str]:
    """``event`` as the event table keeps it (its texts cut to the field widths), as
    :meth:`TrialWriter.event_rows` reads it back."""
    t, k, kind, msg = event
    cut = (kind.encode()[:_KIND_BYTES], msg.encode()[:_MESSAGE_BYTES])
    return float(t), int(k), cut[0].decode(errors="replace"), cut[1].decode(errors="replace")


LIBVER = ("earliest", "v110")


@dataclass(frozen=True)
class Storage:
    """How the datasets are laid out: chunk rows, filters, chunk cache."""

    chunk_rows: int = CHUNK_ROWS
    compress: bool = True  #: round where a channel has a precision, then shuffle + deflate
    deflate_level: int = 4
    #: chunk cache per dataset, in chunks (HDF5's default: 8 MiB whatever the chunk): enough that
    #: one drain of the simulated plant (a few thousand rows) never evicts the chunk that holds
    #: the last flush's rows, so no chunk reaches the disk outside a flush
    cache_chunks: int | None = 16

    def filters(self) -> dict[str, Any]:
        """h5py ``create_dataset`` keywords of the closed file's datasets (:func:`compress_file`);
        while the trial runs they have none (see the module's docstring)."""
        if not self.compress:
            return {}
        return {"shuffle": True, "compression": "gzip", "compression_opts": self.deflate_level}

    def describe(self, ch: Channel, *, closed: bool = False) -> str:
        """The dataset's ``filters`` attribute: what a reader needs to know about its values,
        while the trial runs (uncompressed) or in the closed file (``closed``)."""
        if not self.compress:
            return "none; exact"
        kept = (
            f"rounded to multiples of precision = 2^{int(math.log2(ch.precision))} {ch.unit} before storing"
            if ch.precision is not None
            else "exact"
        )
        return f"{self.closed_filters if closed else RUNNING_FILTERS}; {kept}"

    @property
    def closed_filters(self) -> str:
        return f"shuffle, deflate {self.deflate_level}"


#: the ``filters`` attribute's first part while the trial runs (:func:`compress_file` replaces it)
RUNNING_FILTERS = "none while the trial runs (compressed when it closes)"

#: the storage of every trial file written since issue 11 (``exo run-trial``, write_trial_file)
STORAGE = Storage()
#: the storage before it: uncompressed 4096-row chunks, HDF5's default chunk cache (benchmarks)
UNCOMPRESSED = Storage(chunk_rows=4096, compress=False, cache_chunks=None)


def quantize(values: np.ndarray, precision: float) -> np.ndarray:
    """``values`` rounded to the nearest multiple of ``precision`` (a power of two: both steps are
    exact in float64); NaN, infinities and values too large for the step to matter (from
    2^52 x ``precision`` on, float64's own spacing is coarser) unchanged."""
    x = np.asarray(values, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        small = np.abs(x) < 2.0**52 * precision
    return np.where(small, np.round(np.where(small, x, 0.0) / precision) * precision, x)


def as_stored(
    blocks: Mapping[str, Mapping[str, np.ndarray]], storage: Storage | None = None
) -> dict[str, dict[str, np.ndarray]]:
    """``blocks`` (``{group: {channel: samples}}``) as a trial file stores them: the channels with
    a precision rounded to it (groups other than /signals and /truth, and unknown channels,
    unchanged). Sweeps use it so that their in-memory trials equal what ``run-trial`` writes."""
    storage = STORAGE if storage is None else storage
    tables = {"signals": SIGNALS, "truth": TRUTH}
    out: dict[str, dict[str, np.ndarray]] = {}
    for g, block in blocks.items():
        prec = {ch.name: ch.precision for ch in tables.get(g, ())} if storage.compress else {}
        out[g] = {name: quantize(arr, p) if (p := prec.get(name)) is not None else arr for name, arr in block.items()}
    return out


class DiskFullError(OSError):
    """A write failed because the output disk is full (HDF5's own message is a paragraph)."""

    def __init__(self) -> None:
        super().__init__(errno.ENOSPC, DISK_FULL)

    def __str__(self) -> str:
        return DISK_FULL


DISK_FULL = "the disk is full"


def is_disk_full(err: BaseException | str) -> bool:
    """Whether ``err`` (an OSError, h5py's RuntimeError quoting the errno, or its text from the
    writer process) is a full disk."""
    if isinstance(err, OSError) and err.errno == errno.ENOSPC:
        return True
    text = str(err)
    return any(t in text for t in (DISK_FULL, "No space left on device", "errno = 28", "[Errno 28]"))


def _writer_error(err: BaseException) -> BaseException:
    return DiskFullError() if is_disk_full(err) else err


class FlushedTail:
    """What a trial file's last successful flush wrote into each dataset's last, partly filled
    chunk (a copy of at most one chunk per dataset), and the rows appended since.

    A flush that fails on a full disk leaves that chunk in a state HDF5 does not vouch for: its
    cache may have dropped the dirty chunk, and the chunk index in memory may have lost it
    ("B-tree key not found" when the salvage then resized the dataset; the file, reopened, then
    held only the chunks before it: 2 to 1002 samples of the last flush lost in 9 of 9 full-disk
    runs). The salvage (:meth:`TrialWriter.salvage`, :meth:`TrialWriter.repair`) rewrites that
    chunk's rows from here once the reserve is released, so the file keeps every sample of its
    last good flush. Keyed by dataset path (``signals/force``, ``events``, ``clock/lsl_time``).
    """

    def __init__(self) -> None:
        #: rows of each dataset at the last successful flush
        self.flushed: dict[str, int] = {}
        #: rows ``flushed - len(tail) : flushed`` of each dataset (the last chunk's, as written)
        self.tail: dict[str, np.ndarray] = {}
        self._pending: dict[str, tuple[int, int, list[np.ndarray]]] = {}

    def start(self, key: str, ds: h5py.Dataset) -> None:
        """Track ``ds`` as the file holds it now (just flushed: a new or reopened file)."""
        n = int(ds.shape[0])
        chunk = int(ds.chunks[0]) if ds.chunks else max(1, n)
        self.flushed[key] = n
        self.tail[key] = np.asarray(ds[n - n % chunk : n]) if n % chunk else np.zeros(0, dtype=ds.dtype)

    def appended(self, key: str, rows: int, chunk: int, values: np.ndarray) -> None:
        """``values`` were just written at the end of dataset ``key`` (of ``chunk``-row chunks,
        now ``rows`` long; passed in: h5py's ``shape`` and ``chunks`` cost 20 us a call)."""
        parts = self._pending[key][2] if key in self._pending else []
        parts.append(values)
        self._pending[key] = (rows, chunk, parts)

    def start_row(self, key: str) -> int:
        return self.flushed.get(key, 0) - len(self.tail.get(key, ()))

    def pending(self, key: str) -> np.ndarray | None:
        """The rows appended to ``key`` since the last successful flush (None: none)."""
        if key not in self._pending:
            return None
        return np.concatenate(self._pending[key][2])

    def tail_of(self, key: str, dtype: np.dtype[Any]) -> np.ndarray:
        return self.tail[key] if key in self.tail else np.zeros(0, dtype=dtype)

    def discard(self) -> None:
        """Forget what was appended since the last successful flush (the salvage drops it)."""
        self._pending.clear()

    def copy(self) -> FlushedTail:
        other = FlushedTail()
        other.flushed = dict(self.flushed)
        other.tail = dict(self.tail)
        return other

    def commit(self) -> None:
        """The flush succeeded: what was appended is in the file; keep its last chunk's rows."""
        for key, (n, chunk, parts) in self._pending.items():
            keep = n % chunk
            have = [self.tail[key], *parts] if key in self.tail else parts
            taken: list[np.ndarray] = []
            need = keep
            for part in reversed(have):
                if need <= 0:
                    break
                taken.append(part[max(0, len(part) - need) :])
                need -= len(taken[-1])
            self.tail[key] = np.concatenate(taken[::-1]) if taken else np.zeros(0, dtype=parts[-1].dtype)
            self.flushed[key] = n
        self._pending.clear()


class FileRoom:
    """Disk room set aside inside a trial file, past its end, before HDF5 writes there.

    A flush that fails on a full disk leaves HDF5's chunk index half-written (its cache then
    said "B-tree key not found", and the reopened file had lost complete chunks of its last good
    flush, which :class:`FlushedTail` cannot give back: 1056 to 1984 samples lost in 7 of 15
    full-disk runs without this reservation; 0 in 16 of 16 with it). So before each drain the writer
    reserves, with ``fallocate(FALLOC_FL_KEEP_SIZE)``, the blocks that the drain's rows and
    metadata will take beyond the file's end (:meth:`ensure`): HDF5 then writes only into blocks
    that are already the file's and never meets a full disk, and a disk that is full fails the
    reservation instead, before anything of the drain is written, with the file as its last
    flush left it. What is left reserved past the end is given back when the file closes
    (:meth:`release`). A file system without ``fallocate`` (and macOS) reserves nothing:
    the salvage's other defences (:class:`FlushedTail`, :meth:`TrialWriter.repair`) remain."""

    _KEEP_SIZE = 0x01  # FALLOC_FL_KEEP_SIZE, linux/falloc.h
    #: beyond the rows: the chunk index, object headers, attributes a flush rewrites
    METADATA_BYTES = 512 * 1024

    def __init__(self, path: Path) -> None:
        self._fd: int | None = None
        self._fallocate = _libc_fallocate()
        if self._fallocate is None:
            return
        with contextlib.suppress(OSError):
            self._fd = os.open(path, os.O_RDWR)

    def ensure(self, nbytes: int) -> None:
        """Reserve ``nbytes`` + :data:`METADATA_BYTES` past the file's end; raise
        :class:`DiskFullError` if the disk has not that room."""
        if self._fd is None or self._fallocate is None:
            return
        end = os.fstat(self._fd).st_size
        if self._fallocate(self._fd, self._KEEP_SIZE, end, nbytes + self.METADATA_BYTES) != 0:
            err = ctypes.get_errno()
            if err == errno.ENOSPC:
                raise DiskFullError()
            self.close()  # EOPNOTSUPP (a file system without it): reserve nothing from now on

    def release(self) -> None:
        """Give back what is reserved past the file's end (the file's bytes are untouched)."""
        if self._fd is not None:
            # a file that shrinks loses every block past its new end (the reserved ones too:
            # punching a hole past the end does nothing on ext4); it is closed by HDF5 by now
            with contextlib.suppress(OSError):
                end = os.fstat(self._fd).st_size
                os.ftruncate(self._fd, end + 1)
                os.ftruncate(self._fd, end)
        self.close()

    def close(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None


@functools.cache
def _libc_fallocate() -> Callable[[int, int, int, int], int] | None:
    """Linux's ``fallocate(2)`` (os.posix_fallocate has no mode), or None elsewhere."""
    if not sys.platform.startswith("linux"):
        return None
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = libc.fallocate
        fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int64, ctypes.c_int64]
        fn.restype = ctypes.c_int
        return fn  # type: ignore[no-any-return]
    return None


def _event_tuples(rows: np.ndarray) -> list[tuple[float, int, str, str]]:
    """Rows of the event table as :meth:`TrialWriter.add_events` takes them."""
    return [
        (float(t), int(k), bytes(kind).decode(errors="replace"), bytes(msg).decode(errors="replace"))
        for t, k, kind, msg in rows
    ]


def _rewrite_tail(ds: h5py.Dataset, start: int, values: np.ndarray) -> bool:
    """Cut ``ds`` to ``start + len(values)`` rows, write ``values`` (what its last good flush
    wrote there: the same bytes, in place, in a chunk that is still there; a new chunk where a
    failed flush dropped it) from row ``start`` on and read them back. False if that failed
    (``ds`` is then cut to ``start`` rows, if HDF5 allows)."""
    try:
        ds.resize((start + len(values),))
        if len(values):
            ds[start:] = values
            if not _same(ds[start:], values):
                raise OSError(f"{ds.name}: rows {start}: read back different values")
        return True
    except Exception:
        with contextlib.suppress(Exception):
            ds.resize((start,))
        return False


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
                )
                ds.attrs["unit"] = ch.unit
                ds.attrs["description"] = ch.description
                if storage.compress and exact.precision is not None:
                    ds.attrs["precision"] = float(exact.precision)
                ds.attrs["filters"] = storage.describe(exact)
                self._ds[f"{gname}/{ch.name}"] = ds
        ev = self._f.create_dataset("events", shape=(0,), maxshape=(None,), dtype=EVENT_DTYPE, chunks=(64,))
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
        if self._layout is None:  # chunk rows, bytes per row of all datasets (h5py: 20 us a look-up)
            first = next(iter(self._ds.values()))
            self._layout = (int(first.chunks[0]), sum(ds.dtype.itemsize for ds in self._ds.values()))
        chunk, row_bytes = self._layout
        # the room the new rows' chunks take, set aside before HDF5 writes any of them
        chunks_now, chunks_after = -(-self.rows // chunk), -(-(self.rows + n) // chunk)  # ceil division
        self.room.ensure((chunks_after - chunks_now) * chunk * row_bytes)
        stored = as_stored({g: blocks[g] for g, _ in self._groups}, self.storage)
        for gname, channels in self._groups:
            block = stored[gname]
            for ch in channels:
                ds = self._ds[f"{gname}/{ch.name}"]
                ds.resize((self.rows + n,))
                ds[self.rows :] = block[ch.name]
                self.tails.appended(
                    f"{gname}/{ch.name}", self.rows + n, chunk, np.asarray(block[ch.name], dtype=ch.dtype)
                )
        self.rows += n
        return stored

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
        self.flushed_rows = self.rows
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
        if storage.compress:
            compress_file(path, storage)
        return n

    def close(self, status: str, reason: str = "", *, compress: bool = True) -> None:
        """Set the final status (``complete`` or ``aborted``) and close the file; then (unless not
        ``compress``: call :meth:`compress` later) replace it by its compressed copy."""
        if not self._f.id.valid:
            return
        if status not in (STATUS_COMPLETE, STATUS_ABORTED):
            raise ValueError(status)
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
        if self.storage.compress:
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


def written_storage(f: h5py.File) -> Storage:
    """The storage an open trial file was written with: :data:`STORAGE` since issue 11 (its
    channels carry a ``precision``), else the first release's :data:`UNCOMPRESSED`."""
    force = f.get("signals/force")
    return STORAGE if force is None or "precision" in force.attrs else UNCOMPRESSED


def compress_file(path: str | Path, storage: Storage = STORAGE, *, fsync: bool = False) -> str | None:
    """Replace the closed trial file ``path`` by a copy whose chunked datasets are compressed
    (``storage``'s filters, the same chunks), with everything else as it was: groups, attributes,
    events, ``/clock``. The copy is written beside it chunk by chunk (memory stays bounded), read
    back and compared with the original sample for sample, and only then put in its place
    (``os.replace`` in the same folder: a reader sees the whole old file or the whole new one).

    Returns None when done; otherwise the file is left as it was (uncompressed, complete and
    valid) and the one-line reason is returned and printed to stderr: a disk without room for
    the copy, or any other failure of the copy, never fails the trial."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.z.part")
    try:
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


def _mb(path: Path) -> str:
    try:
        return f"{path.stat().st_size / 1e6:.1f} MB"
    except OSError:
        return "size unknown"


#: the room :func:`compress_file` wants free before it starts, as a fraction of the uncompressed
#: file, plus :data:`COPY_ROOM_BYTES`: the copy is 0.22 of it for the simulated plant (10 and 450
#: cycles, benchmarks/bench_close.py), 0.38 for the rig (session.BYTES_PER_TICK: its timing
#: channels hardly compress)
COPY_ROOM_FRACTION = 0.5
COPY_ROOM_BYTES = 1 << 20


def copy_room(raw_bytes: int) -> int:
    """Bytes free that :func:`compress_file` needs to compress a file of ``raw_bytes``."""
    return int(raw_bytes * COPY_ROOM_FRACTION) + COPY_ROOM_BYTES


#: chunks copied at a time by :func:`compress_file` (64 x 1024 float64 rows: 512 KiB)
_COPY_CHUNKS = 64


#: read keywords of :func:`compress_file`: no chunk cache (it reads many chunks at a time, once;
#: HDF5's default of 1 MiB per dataset held 25 MiB per file for nothing)
_NO_CACHE: dict[str, Any] = {"locking": False, "rdcc_nbytes": 0}


def _write_compressed(src_path: Path, dst_path: Path, storage: Storage) -> None:
    src = h5py.File(src_path, "r", **_NO_CACHE)
    try:
        _small_metadata_cache(src)
        dst = h5py.File(dst_path, "w", libver=LIBVER, **_cache(storage))
        try:
            _copy_group(src, dst, storage)
            dst.close()
        except BaseException:
            _force_close(dst)
            raise
    finally:
        src.close()


def _copy_attrs(src: h5py.HLObject, dst: h5py.HLObject) -> None:
    for key in src.attrs:
        aid = src.attrs.get_id(key)
        dst.attrs.create(key, src.attrs[key], dtype=aid.dtype)


def _copy_group(src: h5py.Group, dst: h5py.Group, storage: Storage) -> None:
    _copy_attrs(src, dst)
    for name, obj in src.items():
        if isinstance(obj, h5py.Group):
            _copy_group(obj, dst.create_group(name), storage)
            continue
        if not isinstance(obj, h5py.Dataset):
            continue
        if obj.chunks is None or obj.ndim == 0:  # chunked N-D (/streams/<name>/data): by rows
            ds = dst.create_dataset(name, data=obj[()], dtype=obj.dtype)
            _copy_attrs(obj, ds)
            continue
        ds = dst.create_dataset(
            name, shape=obj.shape, maxshape=obj.maxshape, dtype=obj.dtype, chunks=obj.chunks, **storage.filters()
        )
        step = int(obj.chunks[0]) * _COPY_CHUNKS
        for i in range(0, int(obj.shape[0]), step):
            ds[i : i + step] = obj[i : i + step]
        _copy_attrs(obj, ds)
        text = ds.attrs.get("filters")
        if isinstance(text, str) and text.startswith(RUNNING_FILTERS):
            ds.attrs["filters"] = storage.closed_filters + text[len(RUNNING_FILTERS) :]


def _check_copy(src_path: Path, dst_path: Path) -> None:
    """Raise unless every dataset, group and attribute of ``dst_path`` equals ``src_path``'s
    (bit for bit: a NaN equals a NaN), the ``filters`` attributes apart."""
    with h5py.File(src_path, "r", **_NO_CACHE) as a, h5py.File(dst_path, "r", **_NO_CACHE) as b:
        _small_metadata_cache(a)
        _small_metadata_cache(b)
        _check_group(a, b)


def _same(x: Any, y: Any) -> bool:
    x, y = np.asarray(x), np.asarray(y)
    if x.dtype != y.dtype or x.shape != y.shape:
        return False
    if x.dtype.hasobject:
        return bool(np.array_equal(x, y))
    return bool(x.tobytes() == y.tobytes())


def _check_group(a: h5py.Group, b: h5py.Group) -> None:
    if set(a.attrs) != set(b.attrs) or set(a) != set(b):
        raise OSError(f"the compressed copy of {a.name} lacks some of its objects or attributes")
    for key in a.attrs:
        if key != "filters" and not _same(a.attrs[key], b.attrs[key]):
            raise OSError(f"the compressed copy's attribute {a.name}:{key} differs")
    for name, x in a.items():
        y = b[name]
        if isinstance(x, h5py.Group):
            _check_group(x, y)
            continue
        if not isinstance(x, h5py.Dataset):
            continue
        if not isinstance(y, h5py.Dataset) or x.shape != y.shape or x.dtype != y.dtype:
            raise OSError(f"the compressed copy of {x.name} has another shape or type")
        step = int(x.chunks[0]) * _COPY_CHUNKS if x.chunks and x.ndim >= 1 else max(1, int(x.shape[0]) if x.ndim else 1)
        if x.ndim == 0:
            ok = _same(x[()], y[()])
        else:
            ok = all(_same(x[i : i + step], y[i : i + step]) for i in range(0, int(x.shape[0]), step))
        if not ok:
            raise OSError(f"the compressed copy of {x.name} reads back different samples")
        for key in x.attrs:
            if key != "filters" and not _same(x.attrs[key], y.attrs[key]):
                raise OSError(f"the compressed copy's attribute {x.name}:{key} differs")


def _allocated_rows(ds: h5py.Dataset) -> int:
    """Rows of chunked dataset ``ds`` below its first chunk that is not in the file."""
    rows, chunk = int(ds.shape[0]), int(ds.chunks[0]) if ds.chunks else 0
    if not chunk or not rows:
        return rows
    need = -(-rows // chunk)
    have = ds.id.get_num_chunks()
    if have >= need:
        return rows
    starts = {int(ds.id.get_chunk_info(i).chunk_offset[0]) for i in range(have)}
    first_missing = next(j for j in range(need) if j * chunk not in starts)
    return first_missing * chunk


def _small_metadata_cache(f: h5py.File) -> None:
    """At most 2 MiB of HDF5 metadata cache per file (its default grows to 32 MiB): the chunk
    index of a long trial is written, not read back."""
    cfg = f.id.get_mdc_config()
    cfg.set_initial_size = True
    cfg.initial_size = 1 << 20
    cfg.min_size = 1 << 19
    cfg.max_size = 2 << 20
    f.id.set_mdc_config(cfg)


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


def _force_close(f: h5py.File) -> None:
    """Close ``f``'s datasets and then the file itself, ignoring HDF5's complaints (it cannot
    write what its cache still holds)."""
    fid = f.id
    for kinds in (h5py.h5f.OBJ_LOCAL | ~h5py.h5f.OBJ_FILE, h5py.h5f.OBJ_LOCAL | h5py.h5f.OBJ_FILE):
        with contextlib.suppress(Exception):
            fid._close_open_objects(kinds)


def _cache(storage: Storage) -> dict[str, Any]:
    """``h5py.File`` chunk-cache keywords: ``cache_chunks`` chunks per dataset, written ones
    evicted first (``rdcc_w0=1``)."""
    if storage.cache_chunks is None:
        return {}
    row_bytes = 8  # the widest channel (float64)
    return {"rdcc_nbytes": storage.cache_chunks * storage.chunk_rows * row_bytes, "rdcc_nslots": 521, "rdcc_w0": 1.0}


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
        # every file closed with its status first, then each compressed: a kill during the
        # compression of one leaves none of them ``running``
        for w, (status, reason) in zip(self.writers, statuses, strict=True):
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


class Ballast:
    """A reserve file in the output folder, created before the trial and deleted when the disk
    fills, so that the writer has room to cut its datasets back to the last good flush, write
    the events and status, and close each file whole (HDF5 writes metadata when it closes; on a
    full disk it cannot, and an unclosed file crashed the interpreter at exit)."""

    #: per trial file: every chunk the cache can hold dirty when a flush fails (``cache_chunks``
    #: uncompressed chunks of every dataset: the file is compressed only when it closes), and
    #: 1 MiB for the metadata HDF5 rewrites when it closes. With 1 MiB in all, the salvage's own
    #: flush failed too, and closing the file after it crashed HDF5 (a segmentation fault in 3
    #: of 6 full-disk runs of a 10-cycle trial on a 24 MB tmpfs)
    BYTES_PER_FILE = (STORAGE.cache_chunks or 16) * STORAGE.chunk_rows * 8 * (
        len(SIGNALS) + len(TRUTH) + len(TIMING)
    ) + (1024 * 1024)

    def __init__(self, folder: Path, files: int) -> None:
        self.path = Path(folder) / f".exo-reserve-{os.getpid()}"
        self.size = self.BYTES_PER_FILE * max(1, files)
        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            try:
                os.posix_fallocate(fd, 0, self.size)
            except OSError as err:
                if err.errno not in (errno.EOPNOTSUPP, errno.EINVAL):
                    raise
                os.write(fd, bytes(self.size))  # a file system without fallocate
        except BaseException:
            os.close(fd)
            self.release()
            raise
        os.close(fd)

    def release(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()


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
    storage: Storage = STORAGE,
) -> Path:
    """Write a whole trial at once (tests, converters, synthetic data). Same layout as the loop's."""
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
