"""How a trial file is laid out: its storage (chunk rows, filters, chunk cache, the HDF5 file
format), the rounding of the channels with a ``precision`` (:func:`quantize`, :func:`as_stored`),
the event table's field widths, and the small h5py helpers that open, compare and close a file.
Everything else in :mod:`exo_cli.trial` builds on these; nothing here writes a trial.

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

:data:`AS_WRITTEN` is the other layout, with no copy at close: the sampled datasets declare the
filters from the start and :class:`~exo_cli.trial.chunks.ChunkAppender` writes each chunk once,
compressed, when it is full (nothing moves, so the hazard above does not arise); the last,
partly filled chunk's rows wait in memory until the file closes. The simulated plant's files
and files written at once use it (a crash there costs at most ``chunk_rows - 1`` rows more than
a flush interval); the rig's files, where a flush interval is 100 samples, keep :data:`STORAGE`.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import h5py
import numpy as np

from exo_cli.trial.schema import EVENT_DTYPE, SIGNALS, TRUTH, Channel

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
    #: compress whole chunks as they are written (:mod:`exo_cli.trial.chunks`), no copy at close
    as_written: bool = False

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
        return f"{self.closed_filters if closed or self.as_written else RUNNING_FILTERS}; {kept}"

    @property
    def closed_filters(self) -> str:
        return f"shuffle, deflate {self.deflate_level}"


#: the ``filters`` attribute's first part while the trial runs (:func:`compress_file` replaces it)
RUNNING_FILTERS = "none while the trial runs (compressed when it closes)"

#: the storage of every trial file written since issue 11 (``exo run-trial``, write_trial_file)
STORAGE = Storage()
#: the storage before it: uncompressed 4096-row chunks, HDF5's default chunk cache (benchmarks)
UNCOMPRESSED = Storage(chunk_rows=4096, compress=False, cache_chunks=None)
#: :data:`STORAGE`'s chunks, filters and rounding, compressed as written (the module's docstring)
AS_WRITTEN = Storage(as_written=True)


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
    unchanged). The writer rounds with it; a sweep's in-memory trials are rounded the same way by
    :func:`exo_cli.trial.stored.stored_channels` (compiled, the same bits: tests/trial/test_stored.py)."""
    storage = STORAGE if storage is None else storage
    tables = {"signals": SIGNALS, "truth": TRUTH}
    out: dict[str, dict[str, np.ndarray]] = {}
    for g, block in blocks.items():
        prec = {ch.name: ch.precision for ch in tables.get(g, ())} if storage.compress else {}
        out[g] = {name: quantize(arr, p) if (p := prec.get(name)) is not None else arr for name, arr in block.items()}
    return out


def written_storage(f: h5py.File) -> Storage:
    """The storage an open trial file was written with: :data:`STORAGE` since issue 11 (its
    channels carry a ``precision``; :data:`AS_WRITTEN` if they are compressed while it is still
    ``running``), else the first release's :data:`UNCOMPRESSED`."""
    force = f.get("signals/force")
    if force is None:
        return STORAGE
    if "precision" not in force.attrs:
        return UNCOMPRESSED
    return AS_WRITTEN if force.compression is not None and f.attrs.get("status") == "running" else STORAGE


def _same(x: Any, y: Any) -> bool:
    x, y = np.asarray(x), np.asarray(y)
    if x.dtype != y.dtype or x.shape != y.shape:
        return False
    if x.dtype.hasobject:
        return bool(np.array_equal(x, y))
    return bool(x.tobytes() == y.tobytes())


def _small_metadata_cache(f: h5py.File) -> None:
    """At most 2 MiB of HDF5 metadata cache per file (its default grows to 32 MiB): the chunk
    index of a long trial is written, not read back."""
    cfg = f.id.get_mdc_config()
    cfg.set_initial_size = True
    cfg.initial_size = 1 << 20
    cfg.min_size = 1 << 19
    cfg.max_size = 2 << 20
    f.id.set_mdc_config(cfg)


def index_now(ds: h5py.Dataset) -> None:
    """Allocate the chunk index of the empty, chunked dataset ``ds`` now, as it is created (one
    chunk written, then cut away: the index's root stays, empty), so that it reaches the disk
    with the dataset's own flush. Otherwise the first flush that writes rows creates it, and
    HDF5 writes the dataset's header, which then points at the new index, before the index
    itself and before the superblock's end of file: a kill between those writes left a file
    that opens but whose datasets do not read ("addr overflow"; seen on a killed 3-subject run,
    and at every point of that flush's metadata writes where strace killed the writer:
    tests/trial/test_kill_inside_flush.py). With the index in place, a kill there leaves the
    file as its last flush was."""
    rows = int(ds.chunks[0]) if ds.chunks else 0
    if not rows or ds.shape[0] != 0:
        return
    ds.resize(rows, axis=0)
    ds[0] = np.zeros(ds.shape[1:], dtype=ds.dtype)
    ds.resize(0, axis=0)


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
