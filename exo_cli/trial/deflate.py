"""Compression while the trial is written, in a helper process (:class:`ChunkDeflater`).

A trial file is written uncompressed (a flush then costs 0.1-0.25 ms instead of 5-12 ms, and a
crash leaves a file HDF5 can open: design/engineering-notes.md) and replaced by its compressed
copy when it closes (:func:`exo_cli.trial.writer.compress_file`). That copy cost about 0.6 s per
10-cycle file at close, most of it deflate. Here the rows each append writes are also sent to a
helper process, which shuffles and deflates every chunk as soon as it is complete, exactly as
HDF5's shuffle and deflate filters would (the same bytes: zlib at the storage's level over the
byte-transposed chunk), on the other core, while the trial runs, and inflates each again to check
that it gives the chunk's bytes back. At close the copy takes those chunks as they are
(``write_direct_chunk``) and compresses only the last, partial one. The check of the copy then
reads those chunks' stored bytes back and compares them with the ones made here, and compares the
digest of the uncompressed bytes each was made from (checked here to be what it inflates to) with
the digest of the uncompressed file's chunk at the same place; the other chunks are read back and
compared sample for sample as before. A wrong chunk can only leave the file uncompressed.

Nothing here is needed for a file to be whole: the uncompressed file is written as before, and a
helper that fails, falls behind past its memory bound or is killed just sends fewer chunks
(those are compressed at close). It runs at normal priority: on the rig the control loop runs
at SCHED_FIFO, which no normal process preempts, and the helper's work is small there (about
0.3 s of one core per 80 s of trial); on the simulated plant it is the other core's work.
"""

from __future__ import annotations

import collections
import contextlib
import fcntl
import hashlib
import os
import queue
import struct
import subprocess
import sys
import threading
import zlib
from typing import BinaryIO, cast

import numpy as np

#: compressed bytes the helper keeps at most (a simulated 10-cycle file's chunks take 2.7 MB, so
#: about 20 minutes of trial); past it, and for raw rows queued past :data:`QUEUE_BYTES` (the
#: helper fallen behind), a dataset's later chunks are left to the copy at close
KEEP_BYTES = 64 << 20
QUEUE_BYTES = 64 << 20

_DATA, _COLLECT = b"D", b"C"
_F_SETPIPE_SZ = 1031  # Linux fcntl.h
_HEAD = struct.Struct("<HBQ")  # key bytes, item size, data bytes
_COUNT = struct.Struct("<I")
_DIGEST = 16


def shuffled(chunk: bytes, itemsize: int) -> bytes:
    """HDF5's shuffle filter: byte ``j`` of every element, for ``j`` in 0..itemsize-1 in turn."""
    if itemsize == 1:
        return chunk
    return np.frombuffer(chunk, np.uint8).reshape(-1, itemsize).T.tobytes()


def unshuffled(data: bytes, itemsize: int) -> bytes:
    """The inverse of :func:`shuffled` (what HDF5 does reading a shuffled chunk)."""
    if itemsize == 1:
        return data
    return np.frombuffer(data, np.uint8).reshape(itemsize, -1).T.tobytes()


def digest(chunk: bytes) -> bytes:
    """What names a chunk's uncompressed bytes (BLAKE2b, 16 bytes): the check of the copy compares
    it with the uncompressed file's chunk instead of inflating the copy's."""
    return hashlib.blake2b(chunk, digest_size=16).digest()


def deflated_chunk(chunk: bytes, itemsize: int, level: int) -> bytes | None:
    """A whole chunk as HDF5 stores it under ``shuffle, deflate level``, checked: None unless
    inflating and unshuffling it gives ``chunk`` back byte for byte (what HDF5 will do reading it)."""
    z = zlib.compress(shuffled(chunk, itemsize), level)
    return z if unshuffled(zlib.decompress(z), itemsize) == chunk else None


class ChunkDeflater:
    """The helper process of one trial file. :meth:`feed` each dataset's appended rows (in order,
    from row 0); :meth:`collect` once, after the last, for the complete chunks compressed so far.
    Any failure of the helper only means fewer chunks back."""

    def __init__(self, chunk_rows: int, level: int) -> None:
        self.chunk_rows = chunk_rows
        self.level = level
        self._proc: subprocess.Popen[bytes] | None = None
        self._fd = -1
        self._out: collections.deque[bytes] = collections.deque()  # what the pipe has not taken yet
        self._waiting = 0
        self.failed = False

    def _start(self) -> subprocess.Popen[bytes] | None:
        if self._proc is None and not self.failed:
            try:
                self._proc = subprocess.Popen(
                    [sys.executable, "-m", "exo_cli.trial.deflate", str(self.chunk_rows), str(self.level)],
                    stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.DEVNULL,
                    close_fds=True,
                    bufsize=0,
                )
            except OSError:
                self.failed = True
                return None
            assert self._proc.stdin is not None
            self._fd = self._proc.stdin.fileno()
            with contextlib.suppress(OSError):  # a larger pipe: fewer, longer writes
                fcntl.fcntl(self._fd, _F_SETPIPE_SZ, 1 << 20)
            os.set_blocking(self._fd, False)  # the writer never waits for the helper
        return self._proc

    def feed(self, key: str, rows: np.ndarray) -> None:
        """Rows appended to dataset ``key`` (``signals/force``), as stored. Never blocks: what the
        pipe does not take now waits here (at most :data:`QUEUE_BYTES`, else the helper is
        dropped and the file compressed at close as before)."""
        if self._start() is None:
            return
        data = np.ascontiguousarray(rows)
        name = key.encode()
        self._out.append(_DATA + _HEAD.pack(len(name), data.dtype.itemsize, data.nbytes) + name)
        self._out.append(data.tobytes())
        self._waiting += data.nbytes + len(self._out[-2])
        if self._waiting > QUEUE_BYTES:
            self.discard()
            return
        self._push(block=False)

    def _push(self, block: bool) -> None:
        if block:
            os.set_blocking(self._fd, True)
        try:
            while self._out:
                head = self._out[0]
                n = os.write(self._fd, head)
                self._waiting -= n
                if n < len(head):
                    self._out[0] = head[n:]
                else:
                    self._out.popleft()
        except BlockingIOError:
            pass
        except OSError:
            self.discard()

    def collect(self, timeout_s: float = 30.0) -> dict[str, list[tuple[bytes, bytes]]]:
        """The complete chunks of each dataset, from its first, compressed, each with the
        :func:`digest` of its uncompressed bytes; the helper exits."""
        if self._proc is not None and not self.failed:
            self._out.append(_COLLECT)
            self._push(block=True)
        proc, self._proc = self._proc, None
        if proc is None or proc.stdin is None or proc.stdout is None or self.failed:
            if proc is not None:
                _end(proc)
            return {}
        out: dict[str, list[tuple[bytes, bytes]]] = {}
        try:
            proc.stdin.close()
            out = _read_chunks(cast(BinaryIO, proc.stdout))
            proc.wait(timeout_s)
        except (OSError, ValueError, EOFError, struct.error, subprocess.TimeoutExpired):
            out = {}
        finally:
            _end(proc)
        return out

    def discard(self) -> None:
        """Stop the helper, keeping nothing (the file is compressed at close as before)."""
        proc, self._proc = self._proc, None
        self.failed = True
        self._out.clear()
        if proc is not None:
            _end(proc)


def _end(proc: subprocess.Popen[bytes]) -> None:
    for stream in (proc.stdin, proc.stdout):
        if stream is not None:
            with contextlib.suppress(OSError):
                stream.close()
    if proc.poll() is None:
        proc.kill()
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(5)


def _read_exact(stream: BinaryIO, n: int) -> bytes:
    parts, need = [], n
    while need:
        part = stream.read(need)
        if not part:
            raise EOFError
        parts.append(part)
        need -= len(part)
    return b"".join(parts)


def _read_chunks(stream: BinaryIO) -> dict[str, list[tuple[bytes, bytes]]]:
    (keys,) = _COUNT.unpack(_read_exact(stream, _COUNT.size))
    out: dict[str, list[tuple[bytes, bytes]]] = {}
    for _ in range(keys):
        (n,) = _COUNT.unpack(_read_exact(stream, _COUNT.size))
        key = _read_exact(stream, n).decode()
        (chunks,) = _COUNT.unpack(_read_exact(stream, _COUNT.size))
        lengths = struct.unpack(f"<{chunks}I", _read_exact(stream, 4 * chunks))
        out[key] = [(_read_exact(stream, m), _read_exact(stream, _DIGEST)) for m in lengths]
    return out


class _Worker:
    """The helper's side: a reader thread queues what arrives, this thread deflates it."""

    def __init__(self, chunk_rows: int, level: int) -> None:
        self.chunk_rows, self.level = chunk_rows, level
        self.pending: dict[str, bytearray] = {}
        self.done: dict[str, list[tuple[bytes, bytes]]] = {}
        self.stopped: set[str] = set()  # datasets whose later chunks are left to the copy
        self.kept = 0
        self.queued = 0
        self.lock = threading.Lock()
        self.inbox: queue.SimpleQueue[tuple[str, int, bytes] | None] = queue.SimpleQueue()

    def read(self, stream: BinaryIO) -> None:
        try:
            while True:
                op = stream.read(1)
                if op != _DATA:
                    break
                n, itemsize, nbytes = _HEAD.unpack(_read_exact(stream, _HEAD.size))
                key = _read_exact(stream, n).decode()
                data = _read_exact(stream, nbytes)
                with self.lock:
                    if self.queued + nbytes > QUEUE_BYTES:
                        self.stopped.add(key)  # fallen behind: this dataset's rest at close
                        continue
                    self.queued += nbytes
                self.inbox.put((key, itemsize, data))
        except (OSError, EOFError, struct.error, UnicodeDecodeError):
            pass
        self.inbox.put(None)

    def deflate(self) -> None:
        while (item := self.inbox.get()) is not None:
            key, itemsize, data = item
            with self.lock:
                self.queued -= len(data)
            if key in self.stopped:
                continue
            buf = self.pending.setdefault(key, bytearray())
            buf += data
            size = self.chunk_rows * itemsize
            chunks = self.done.setdefault(key, [])
            while len(buf) >= size:
                raw = bytes(buf[:size])
                del buf[:size]
                z = deflated_chunk(raw, itemsize, self.level)
                if z is None or self.kept + len(z) > KEEP_BYTES:
                    self.stopped.add(key)
                    break
                self.kept += len(z)
                chunks.append((z, digest(raw)))

    def send(self, stream: BinaryIO) -> None:
        stream.write(_COUNT.pack(len(self.done)))
        for key, chunks in self.done.items():
            name = key.encode()
            stream.write(_COUNT.pack(len(name)) + name + _COUNT.pack(len(chunks)))
            stream.write(struct.pack(f"<{len(chunks)}I", *(len(z) for z, _ in chunks)))
            for z, d in chunks:
                stream.write(z + d)
        stream.flush()


def main(argv: list[str]) -> int:
    """``python -m exo_cli.trial.deflate CHUNK_ROWS LEVEL``: the helper process."""
    worker = _Worker(int(argv[0]), int(argv[1]))
    stdin = os.fdopen(sys.stdin.fileno(), "rb", buffering=1 << 20)
    reader = threading.Thread(target=worker.read, args=(stdin,), daemon=True)
    reader.start()
    worker.deflate()
    with contextlib.suppress(OSError):  # the writer has gone: nobody to send to
        worker.send(sys.stdout.buffer)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
