"""What keeps a trial file whole when its disk fills: the error a full disk raises
(:class:`DiskFullError`, :func:`is_disk_full`), the room set aside inside the file before each
append (:class:`FileRoom`), the last good flush's partly filled chunks kept in memory
(:class:`FlushedTail`) and how the salvage rewrites them, and the reserve file beside the trial
files (:class:`Ballast`). :meth:`TrialWriter.salvage` and :meth:`TrialWriter.repair`
(:mod:`exo_cli.trial.writer`) use them.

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
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from exo_cli.trial.layout import STORAGE, _same
from exo_cli.trial.schema import SIGNALS, TIMING, TRUTH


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
