"""The verified compressed copy of a closed trial file: how much room it needs
(:func:`copy_room`), the copy written chunk by chunk with the storage's filters
(:func:`_write_compressed`) and its comparison with the original, sample for sample and
attribute for attribute (:func:`_check_copy`). :func:`~exo_cli.trial.writer.compress_file`, which
runs them and swaps the copy in, stays in :mod:`exo_cli.trial.writer` (tests replace these
helpers there).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py

from exo_cli.trial.layout import LIBVER, RUNNING_FILTERS, Storage, _cache, _force_close, _same, _small_metadata_cache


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


def _compressed_already(path: Path, storage: Storage) -> bool:
    """Every chunked dataset of ``path`` has ``storage``'s filters already (a closed file to which
    a hook added datasets written compressed, :mod:`exo_cli.emg.sim_stream`): a copy would be the
    same file."""
    if not storage.compress:
        return False
    want = ("gzip", storage.deflate_level, True)
    found: list[bool] = []

    def visit(_: str, obj: Any) -> None:
        if isinstance(obj, h5py.Dataset) and obj.chunks is not None and obj.ndim >= 1:
            found.append((obj.compression, obj.compression_opts, obj.shuffle) == want)

    with h5py.File(path, "r", **_NO_CACHE) as f:
        f.visititems(visit)
    return all(found)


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
