"""Whole chunks compressed as they are written (:class:`ChunkAppender`), the storage of the
simulated plant's trial files and of files written at once (``Storage.as_written``).

Each chunk of :data:`~exo_cli.trial.layout.CHUNK_ROWS` rows is compressed here, with HDF5's own
two filters done by hand, and written once with ``H5Dwrite_chunk`` (h5py's
``write_direct_chunk``) into a dataset that declares those filters, so h5dump, h5py and MATLAB
read it as any shuffle + deflate dataset (design/trial-format.md "Storage"):

- shuffle: HDF5's ``H5Z_FILTER_SHUFFLE`` stores byte 0 of every element, then byte 1, ...
  (H5Zshuffle.c; a 1-byte type is left as it is): :func:`shuffle` is that transpose;
- deflate: ``H5Z_FILTER_DEFLATE`` is zlib's ``compress2`` at the given level (H5Zdeflate.c),
  the zlib format Python's :func:`zlib.compress` writes.

Why not h5py's own pipeline while the trial runs: a chunk HDF5 compresses is compressed again at
every flush that finds it partly filled, and one that grows moves, its old room freed and given
to another chunk in the same flush (the kill -9 hazard in :mod:`exo_cli.trial.layout`); and
h5py holds the interpreter lock while HDF5 compresses, where :func:`zlib.compress` releases it.
Here a chunk reaches the file only when it is full, never moves and is never written again; the
rows of the last, partly filled chunk stay in memory until the file closes (:meth:`finish`
writes them as a chunk padded with zeros, the dataset's extent ending at the last row). So a
killed writer's file holds every whole chunk up to its last flush: at most ``chunk_rows - 1``
rows fewer than the uncompressed running layout, whose loss is one flush interval.
"""

from __future__ import annotations

import os
import zlib
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import h5py
import numpy as np


def shuffle(chunk: np.ndarray) -> bytes:
    """The bytes of ``chunk`` (C order) as HDF5's shuffle filter stores them: the first byte of
    every element, then the second, ... (elements of one byte: unchanged)."""
    a = np.ascontiguousarray(chunk)
    size = a.dtype.itemsize
    raw = a.view(np.uint8).reshape(-1)
    if size == 1 or raw.size <= size:
        return raw.tobytes()
    return raw.reshape(-1, size).T.tobytes()


def compress_chunk(chunk: np.ndarray, level: int) -> bytes:
    """One chunk as a dataset with HDF5's shuffle then deflate filters (level ``level``) stores it."""
    return zlib.compress(shuffle(chunk), level)


#: the second thread of :func:`compress_chunks`, made on first use; a forked child makes its own
#: (the parent's thread does not exist there, and work sent to it would never run)
_POOL: list[ThreadPoolExecutor] = []
os.register_at_fork(after_in_child=_POOL.clear)


def compress_chunks(chunks: list[np.ndarray], level: int) -> list[bytes]:
    """:func:`compress_chunk` of each, in order: half of them in a second thread when there are
    several (zlib releases the interpreter lock, so the two halves run on two cores; the
    simulated plant's loop waits for its drain anyway)."""
    if len(chunks) < 4:
        return [compress_chunk(c, level) for c in chunks]
    if not _POOL:
        _POOL.append(ThreadPoolExecutor(max_workers=1, thread_name_prefix="exo-deflate"))
    half = len(chunks) // 2
    later = _POOL[0].submit(lambda: [compress_chunk(c, level) for c in chunks[half:]])
    first = [compress_chunk(c, level) for c in chunks[:half]]
    return first + later.result()


def unshuffle(data: bytes, dtype: np.dtype[Any], shape: tuple[int, ...]) -> np.ndarray:
    """The inverse of :func:`shuffle` (tests read chunks back through it and through HDF5)."""
    size = np.dtype(dtype).itemsize
    raw = np.frombuffer(data, dtype=np.uint8)
    if size > 1 and raw.size > size:
        raw = raw.reshape(size, -1).T
    return np.ascontiguousarray(raw).view(dtype).reshape(shape)


class ChunkAppender:
    """Appends rows to one chunked, resizable dataset (1-D, or N x C split by rows) created with
    shuffle + deflate: whole chunks are compressed and written as they fill, the rest is kept
    (:attr:`pending`) until :meth:`finish`. The dataset's extent is always a whole number of
    chunks until then."""

    def __init__(self, ds: h5py.Dataset, level: int) -> None:
        if ds.chunks is None or ds.compression != "gzip" or not ds.shuffle:
            raise ValueError(f"{ds.name}: not a chunked shuffle + deflate dataset")
        self.ds = ds
        self.level = level
        self.chunk = int(ds.chunks[0])
        self.dtype = ds.dtype
        self.file_rows = int(ds.shape[0])  #: rows written into the file (whole chunks)
        if self.file_rows % self.chunk:
            raise ValueError(f"{ds.name}: {self.file_rows} rows is not a whole number of chunks")
        self._tail_shape = (0, *ds.shape[1:])
        self.pending = np.zeros(self._tail_shape, dtype=self.dtype)

    @property
    def rows(self) -> int:
        """Rows appended: in the file and pending."""
        return self.file_rows + int(self.pending.shape[0])

    def append(self, values: np.ndarray) -> np.ndarray:
        """Append ``values`` (already of the dataset's type); returns the rows this call wrote to
        the file (whole chunks, possibly none)."""
        if not values.shape[0]:
            return values[:0]
        rows = np.concatenate([self.pending, values]) if self.pending.shape[0] else values
        whole = (rows.shape[0] // self.chunk) * self.chunk
        if whole:
            self._write(rows[:whole])
        self.pending = np.array(rows[whole:], dtype=self.dtype)  # a copy: the caller reuses its buffer
        return rows[:whole]

    def _write(self, rows: np.ndarray) -> None:
        """Write ``rows`` (whole chunks; or one partial chunk padded with zeros) from
        :attr:`file_rows` on, growing the extent first (a chunk lies inside it)."""
        n = rows.shape[0]
        start = self.file_rows
        self.ds.resize((start + n, *self.ds.shape[1:]))
        zero = (0,) * (self.ds.ndim - 1)
        parts = []
        for i in range(0, n, self.chunk):
            part = rows[i : i + self.chunk]
            if part.shape[0] < self.chunk:  # the last chunk of a closed file: HDF5 stores it whole
                full = np.zeros((self.chunk, *part.shape[1:]), dtype=self.dtype)
                full[: part.shape[0]] = part
                part = full
            parts.append(part)
        for i, data in zip(range(0, n, self.chunk), compress_chunks(parts, self.level), strict=True):
            self.ds.id.write_direct_chunk((start + i, *zero), data)
        self.file_rows = start + n

    def finish(self) -> None:
        """Write the pending rows as the last chunk (the file is closing)."""
        if self.pending.shape[0]:
            self._write(self.pending)
            self.pending = np.zeros(self._tail_shape, dtype=self.dtype)

    def cut(self, rows: int) -> None:
        """Forget what was appended past ``rows`` (a whole number of chunks in the file: the
        salvage after a full disk cuts back to its last flush)."""
        if rows % self.chunk or rows > self.file_rows:
            raise ValueError(f"{self.ds.name}: cannot cut back to row {rows}")
        self.file_rows = rows
        self.pending = np.zeros(self._tail_shape, dtype=self.dtype)
