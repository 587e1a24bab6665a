"""Bounded reads of untrusted files: what a reader may allocate before it reads a dataset.

Every file the toolkit reads (trial files, plant files, MAT and CSV imports, XDF recordings,
sweep tables) may have been written by a broken logger or a hostile sender. A header can declare
any size: an 11 kB HDF5 file can declare 10^10 samples per dataset (chunked, never written: HDF5
returns the fill value for chunks that are not in the file), and reading it would allocate 80 GB.
Each reader asks this module first; a size that the file cannot really hold is refused with one
sentence naming the file and the dataset (issue #26).

What a file can really hold, by storage:

- HDF5, contiguous: exactly its bytes, which must lie inside the file;
- HDF5, chunked: only the chunks that are in the file; a dataset that needs more chunks than
  were written is mostly fill values, never recorded (:func:`h5_dataset_rows` gives the rows
  below the first missing chunk, for a crashed writer's file that readers cut rather than refuse);
- HDF5 with filters: at most :data:`DEFLATE_MAX_RATIO` times its stored bytes (deflate cannot do
  better than 1032:1, zlib's technical notes; shuffle and fletcher32 do not shrink data);
- virtual or external storage (data in other files) is refused outright;
- text (CSV, TOML): its size on disk, under a stated maximum per format;
- XDF: every samples chunk's declared count must fit in the chunk's own bytes (pyxdf allocates
  the declared count before reading: :func:`check_xdf`);
- Parquet: a stated maximum of rows and cells (run-length and dictionary encoding can make a
  constant column of any length a few bytes, so the file size says nothing).

Plus one stated maximum for each format (:data:`MAX_TRIAL_SAMPLES` etc.).
"""

from __future__ import annotations

import math
import os
import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from exo_cli.errors import ExoError, TrialFileError

#: a sample beyond this magnitude in SI units (s, rad, N, A) is a broken logger's, not a measurement:
#: no sensor of the rig reads 10^12, and squares of larger values overflow the metrics' sums
MAX_ABS_SAMPLE = 1e12
#: deflate's largest possible compression ratio (zlib technical details: 1032:1)
DEFLATE_MAX_RATIO = 1032
#: below this many bytes a dataset is read without looking further (harmless whatever it claims)
SMALL_BYTES = 1 << 20
#: the longest trial a trial file may hold per dataset: 24 h at the 1 kHz control rate
MAX_TRIAL_SAMPLES = 24 * 3600 * 1000
#: the largest MAT or CSV recording `exo import` reads (elements of one variable; 24 h at 1 kHz)
MAX_IMPORT_ELEMENTS = 24 * 3600 * 1000
#: the largest text file (CSV import) read at all
MAX_TEXT_BYTES = 2 << 30
#: the largest plant or protocol file (TOML; a real one is a few kB)
MAX_TOML_BYTES = 1 << 20
#: the largest study table read (decisions.tsv: one line of about 80 bytes per answer)
MAX_TSV_BYTES = 16 << 20
#: the largest XDF recording read (pyxdf holds it all in memory)
MAX_XDF_BYTES = 4 << 30
#: the largest sweep table: rows and cells (rows x columns)
MAX_TABLE_ROWS = 10_000_000
MAX_TABLE_CELLS = 500_000_000


def _gb(nbytes: int) -> str:
    if nbytes >= 1 << 30:
        return f"{nbytes / (1 << 30):.1f} GiB"
    if nbytes >= 1 << 20:
        return f"{nbytes / (1 << 20):.1f} MiB"
    return f"{nbytes / 1024:.1f} kB" if nbytes >= 1024 else f"{nbytes} bytes"


def file_size(path: str | Path) -> int:
    """Size on disk in bytes (0 when it cannot be read)."""
    try:
        return int(os.stat(path).st_size)
    except OSError:
        return 0


def h5_dataset_problem(ds: Any, fsize: int, *, max_elements: int | None = None) -> str | None:
    """Why dataset ``ds`` (an h5py ``Dataset`` or low-level ``DatasetID``) cannot be read whole
    from a file of ``fsize`` bytes, as the end of a sentence, or None when it can.

    Checks the declared elements against ``max_elements`` (the format's stated maximum), then
    the bytes the declaration needs against what the file stores for it (module docstring)."""
    import h5py

    dsid = ds.id if isinstance(ds, h5py.Dataset) else ds
    shape = tuple(int(s) for s in dsid.shape or ())
    n = math.prod(shape)
    itemsize = int(dsid.dtype.itemsize)
    nbytes = n * itemsize
    plist = dsid.get_create_plist()
    layout = plist.get_layout()
    if layout == h5py.h5d.VIRTUAL:
        return "is a virtual dataset (its data lie in other files), which is not read"
    if plist.get_external_count() > 0:
        return "keeps its data in external files, which are not read"
    why = _storage_problem(dsid, plist, layout, shape, itemsize, fsize) if nbytes > SMALL_BYTES else None
    if why is None and max_elements is not None and n > max_elements:
        why = f"declares {n} values, more than the {max_elements} this format allows"
    return why


def _storage_problem(
    dsid: Any, plist: Any, layout: int, shape: tuple[int, ...], itemsize: int, fsize: int
) -> str | None:
    import h5py

    n = math.prod(shape)
    nbytes = n * itemsize
    storage = int(dsid.get_storage_size())
    declared = f"declares {n} values ({_gb(nbytes)})"
    if storage > fsize:
        return f"{declared} but claims {_gb(storage)} of storage in a file of {_gb(fsize)}"
    if layout == h5py.h5d.CONTIGUOUS:
        offset = dsid.get_offset()
        if offset is None or storage < nbytes:
            return f"{declared} but the file holds {_gb(storage)} of them (never written)"
        if int(offset) + nbytes > fsize:
            return f"{declared} that run past the end of the file ({_gb(fsize)}): the file is truncated"
        return None
    if layout == h5py.h5d.CHUNKED:
        chunk = tuple(int(c) for c in plist.get_chunk())
        need = math.prod(-(-s // c) for s, c in zip(shape, chunk, strict=True))
        have = int(dsid.get_num_chunks())
        if have < need:
            return (
                f"{declared} but only {have} of the {need} chunks they need are in the file "
                f"({_gb(fsize)}); the rest were never written"
            )
        if plist.get_nfilters() > 0:
            if storage * DEFLATE_MAX_RATIO < nbytes:
                return f"{declared}, more than {_gb(storage)} of compressed storage can hold"
        elif storage < nbytes - math.prod(chunk) * itemsize:
            return f"{declared} but its chunks hold {_gb(storage)}"
    return None


def h5_dataset_rows(ds: Any) -> int:
    """Rows of 1-D chunked dataset ``ds`` below its first chunk that is not in the file (all
    rows for a contiguous or compact one): what a crashed writer's file really holds."""
    import h5py

    dsid = ds.id if isinstance(ds, h5py.Dataset) else ds
    rows = int(dsid.shape[0]) if dsid.shape else 0
    plist = dsid.get_create_plist()
    if plist.get_layout() != h5py.h5d.CHUNKED or rows == 0:
        return rows
    chunk = int(plist.get_chunk()[0])
    need = -(-rows // chunk)
    have = int(dsid.get_num_chunks())
    if have >= need:
        return rows
    starts = {int(dsid.get_chunk_info(i).chunk_offset[0]) for i in range(have)}
    first_missing = next(j for j in range(need) if j * chunk not in starts)
    return first_missing * chunk


def check_h5_dataset(
    ds: Any,
    path: str | Path,
    name: str,
    *,
    fsize: int | None = None,
    max_elements: int | None = None,
    error: type[ExoError] = TrialFileError,
) -> None:
    """Raise ``error`` (one sentence naming the file and the dataset) unless ``ds`` can be read
    whole (see :func:`h5_dataset_problem`)."""
    size = file_size(path) if fsize is None else fsize
    why = h5_dataset_problem(ds, size, max_elements=max_elements)
    if why is not None:
        raise error(f"{path}: dataset '{name}' {why}; not read.")


#: rows of a dataset read at a time when it is streamed (hashing, copying): about this many bytes
BLOCK_BYTES = 8 << 20


def h5_blocks(ds: Any, block_bytes: int = BLOCK_BYTES) -> Any:
    """Yield dataset ``ds`` (already checked with :func:`check_h5_dataset`) in blocks of rows
    along its first axis, each about ``block_bytes``: a reader that only needs to stream a
    dataset (a digest) never holds the whole of it. A scalar or empty dataset: one block."""
    shape = tuple(int(n) for n in ds.shape or ())
    if not shape or shape[0] == 0:
        yield ds[()]
        return
    row = max(1, math.prod(shape[1:]) * int(ds.dtype.itemsize))
    step = max(1, block_bytes // row)
    for lo in range(0, shape[0], step):
        yield ds[lo : lo + step]


def check_h5_attribute(obj: Any, key: str, path: str | Path, fsize: int, error: type[ExoError]) -> None:
    """Refuse an attribute that declares more bytes than the file holds (HDF5 stores an
    attribute whole, uncompressed, in the file)."""
    aid = obj.attrs.get_id(key)
    shape = tuple(int(n) for n in aid.shape or ())
    nbytes = math.prod(shape) * int(aid.dtype.itemsize)
    if nbytes > max(SMALL_BYTES, fsize):
        where = f"{obj.name}@{key}" if obj.name != "/" else f"@{key}"
        raise error(f"{path}: attribute '{where}' declares {_gb(nbytes)} in a file of {_gb(fsize)}; not read.")


def check_text_file(path: str | Path, limit: int, what: str, error: type[ExoError]) -> None:
    """Refuse a text file (CSV, TOML) larger than the format's stated ``limit``."""
    size = file_size(path)
    if size > limit:
        raise error(f"{path}: {_gb(size)}, more than the {_gb(limit)} a {what} may be; not read.")


def read_text_file(path: str | Path, limit: int, what: str, error: type[ExoError], *, unreadable: str = "") -> str:
    """A UTF-8 text file of at most ``limit`` bytes (:func:`check_text_file`), read whole; one
    sentence naming it otherwise (``unreadable`` ends the one for a file that is not UTF-8)."""
    check_text_file(path, limit, what, error)
    try:
        return Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise error(f"{path}: not a text file (it is not UTF-8){unreadable}.") from None
    except OSError as err:
        raise error(f"{path}: cannot be read ({err.strerror or err}).") from None


def check_mat_v5(path: str | Path, variables: Sequence[str], error: type[ExoError]) -> None:
    """Bound a MAT v5 file's variables before ``scipy.io.loadmat``: each named variable's
    declared elements (``whosmat``) under :data:`MAX_IMPORT_ELEMENTS` and within what the file can
    hold (its size, times deflate's limit: v5 variables may be compressed)."""
    import scipy.io

    fsize = file_size(path)
    try:
        listed = scipy.io.whosmat(str(path))
    except Exception as err:  # scipy raises many kinds for a file that is not MAT
        text = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise error(f"{path}: not a MAT file scipy.io can read ({text}).") from None
    wanted = set(variables)
    for name, shape, cls in listed:
        if name not in wanted:
            continue
        n = math.prod(int(s) for s in shape)
        if n > MAX_IMPORT_ELEMENTS:
            raise error(
                f"{path}: variable '{name}' declares {n} values, more than the {MAX_IMPORT_ELEMENTS} "
                "an import reads; not read."
            )
        # a struct or cell holds its fields' values: bounded by the file's bytes like the rest
        if cls not in ("struct", "cell", "object") and n * 8 > max(fsize, 1) * DEFLATE_MAX_RATIO + SMALL_BYTES:
            raise error(
                f"{path}: variable '{name}' declares {n} values, more than a file of {_gb(fsize)} can hold; not read."
            )


# --- HDF5 global heaps --------------------------------------------------------------------------
_GCOL = b"GCOL"
#: HDF5's global heap object header: index (2), reference count (2), reserved (4), size (8)
_GHEAP_OBJ = 16


def h5_global_heap_problem(path: str | Path) -> str | None:
    """Why HDF5 would loop forever reading a variable-length string of this file, or None.

    Variable-length strings (every text attribute of a trial file) live in global heap
    collections ("GCOL", HDF5 file format spec III.E). HDF5 walks a collection's objects
    advancing by each object's size; a damaged collection whose free-space object (index 0) has
    size 0 never advances, and the library hangs in C code where no timeout reaches it (found
    by benchmarks/fuzz_readers.py with a block of zeroed bytes). This walks every collection the
    same way first, with 8-byte lengths (h5py's default), and names the one that would hang."""
    import mmap

    size = file_size(path)
    if size == 0:
        return None
    with open(path, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        i = mm.find(_GCOL)
        while i >= 0:
            why = _walk_collection(mm, i, size)
            if why:
                return why
            i = mm.find(_GCOL, i + 1)
    return None


def _walk_collection(mm: Any, at: int, fsize: int) -> str | None:
    head = mm[at : at + 16]
    if len(head) < 16 or head[4] != 1 or head[5:8] != b"\0\0\0":
        return None  # not a collection header (version 1, 3 reserved bytes): sample data
    (csize,) = struct.unpack_from("<Q", head, 8)
    if csize < 16 or at + csize > fsize:
        return None  # HDF5 refuses these itself (an error, not a hang)
    p = 16
    while p < csize:
        if p + _GHEAP_OBJ > csize:
            break  # the rest is free space
        idx, _refs = struct.unpack_from("<HH", mm, at + p)
        (osize,) = struct.unpack_from("<Q", mm, at + p + 8)
        need = _GHEAP_OBJ + ((osize + 7) & ~7) if idx > 0 else osize
        if need == 0:
            return f"has a damaged global heap at byte {at} (an object of size 0), which HDF5 cannot read"
        p += need
    return None


# --- XDF ---------------------------------------------------------------------------------------
_XDF_FORMATS = {"float32": 4, "double64": 8, "int8": 1, "int16": 2, "int32": 4, "int64": 8, "string": 1}


def _varlen(buf: bytes, pos: int) -> tuple[int, int]:
    """XDF's variable-length integer at ``pos``: (value, position after it)."""
    if pos >= len(buf):
        raise ValueError("the file ends inside a chunk header")
    width = buf[pos]
    fmt = {1: "<B", 4: "<I", 8: "<Q"}.get(width)
    if fmt is None:
        raise ValueError(f"a length field of {width} bytes (XDF allows 1, 4 or 8)")
    end = pos + 1 + width
    if end > len(buf):
        raise ValueError("the file ends inside a chunk header")
    return int(struct.unpack_from(fmt, buf, pos + 1)[0]), end


def xdf_problem(path: str | Path) -> str | None:
    """Why an XDF file cannot be handed to pyxdf (a phrase for "not a readable XDF file (...)"),
    or None.

    Walks the chunk headers (XDF 1.0 spec: a varlen length, a 2-byte tag, the content): every
    chunk must lie inside the file, and every Samples chunk's declared sample count times the
    smallest bytes a sample of its stream can take must fit in the chunk (pyxdf allocates the
    declared count before it reads the samples)."""
    import re

    size = file_size(path)
    if size > MAX_XDF_BYTES:
        return f"{_gb(size)}, more than the {_gb(MAX_XDF_BYTES)} an XDF recording may be"
    if str(path).endswith((".xdfz", ".gz")):  # pyxdf reads these through gzip
        import gzip

        try:
            with gzip.open(path, "rb") as gz:
                buf = gz.read(MAX_XDF_BYTES + 1)
        except (OSError, EOFError) as err:
            return f"not a readable gzip file: {err}"
        if len(buf) > MAX_XDF_BYTES:
            return f"unpacked, more than the {_gb(MAX_XDF_BYTES)} an XDF recording may be"
    else:
        with open(path, "rb") as fh:
            buf = fh.read()
    if buf[:4] != b"XDF:":
        return "no XDF magic 'XDF:' at its start"
    pos = 4
    streams: dict[int, tuple[int, int]] = {}  # stream id -> (channels, bytes per value)
    try:
        while pos < len(buf):
            length, body = _varlen(buf, pos)
            end = body + length
            if length < 2 or end > len(buf):
                return f"a chunk at byte {pos} of {length} bytes runs past the end of the file"
            tag = struct.unpack_from("<H", buf, body)[0]
            content = body + 2
            if tag in (2, 3, 4, 5, 6) and end - content < 4:
                return f"a chunk at byte {pos} too short for its stream id"
            if tag == 2:  # StreamHeader: XML with channel_count and channel_format
                sid = struct.unpack_from("<I", buf, content)[0]
                xml = buf[content + 4 : end].decode("utf-8", "replace")
                m_count = re.search(r"<channel_count>\s*(\d+)\s*</channel_count>", xml)
                m_fmt = re.search(r"<channel_format>\s*(\w+)\s*</channel_format>", xml)
                if not m_count or not m_fmt or m_fmt.group(1) not in _XDF_FORMATS:
                    return f"stream {sid}'s header has no channel count or no known channel format"
                count = int(m_count.group(1))
                if count < 1 or count > length:
                    return f"stream {sid}'s header declares {count} channels, more than its bytes can describe"
                streams[sid] = (count, _XDF_FORMATS[m_fmt.group(1)])
            elif tag == 3:  # Samples: stream id, varlen sample count, samples
                sid = struct.unpack_from("<I", buf, content)[0]
                if sid not in streams:
                    return f"samples of stream {sid} before (or without) its header"
                nsamples, _ = _varlen(buf, content + 4)
                channels, width = streams[sid]
                least = 1 + channels * width  # a timestamp byte and each value
                if nsamples * least > end - content:
                    room = end - content
                    return (
                        f"a chunk declares {nsamples} samples of stream {sid} in {room} bytes, which cannot hold them"
                    )
            pos = end
    except (ValueError, struct.error) as err:
        return str(err)
    return None


def check_xdf(path: str | Path, error: type[ExoError] = ExoError) -> None:
    """Raise ``error`` naming the file unless :func:`xdf_problem` finds nothing."""
    why = xdf_problem(path)
    if why is not None:
        raise error(f"{path}: not a readable XDF file ({why}); not read.")


def check_parquet(path: str | Path, error: type[ExoError] = ExoError) -> None:
    """Bound a Parquet table by its footer: rows under :data:`MAX_TABLE_ROWS`, cells under
    :data:`MAX_TABLE_CELLS`."""
    import pyarrow.parquet as pq

    try:
        meta = pq.ParquetFile(str(path)).metadata
    except Exception as err:  # pyarrow raises ArrowInvalid, OSError, ... for a broken footer
        raise error(f"{path}: not a readable Parquet table ({str(err).splitlines()[0]}).") from None
    rows, cols = int(meta.num_rows), int(meta.num_columns)
    if rows > MAX_TABLE_ROWS or rows * cols > MAX_TABLE_CELLS:
        raise error(
            f"{path}: declares {rows} rows of {cols} columns, more than the {MAX_TABLE_ROWS} rows "
            f"or {MAX_TABLE_CELLS} cells a sweep table may have; not read."
        )
