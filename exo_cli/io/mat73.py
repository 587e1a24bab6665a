"""Write MAT v7.3 files (HDF5 with MATLAB's 512-byte header and class attributes) with h5py,
for trials too large for MAT v5's 2 GB per variable.

The layout is the one MATLAB itself writes (and the hdf5storage package documents): arrays are
stored transposed (MATLAB is column-major: an N x 1 column is an HDF5 1 x N dataset), each
variable carries ``MATLAB_class``, structs are groups with ``MATLAB_fields``, text is uint16
``char``, cell arrays are object references into ``/#refs#``, empty values carry
``MATLAB_empty``. Only what :mod:`exo_cli.io.exporter` writes is supported: dicts (structs),
numeric vectors and scalars, booleans, strings and object arrays of strings (cells).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

_CLASSES = {
    "f8": "double",
    "f4": "single",
    "i8": "int64",
    "i4": "int32",
    "i2": "int16",
    "i1": "int8",
    "u8": "uint64",
    "u4": "uint32",
    "u2": "uint16",
    "u1": "uint8",
}


def _header() -> bytes:
    text = f"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: {time.asctime()} HDF5 schema 1.00 ."
    raw = text.encode("ascii")[:116].ljust(116, b" ")
    return raw + bytes(8) + b"\x00\x02IM"  # subsystem offset, version 0x0200, endian 'IM'


def _set_class(obj: Any, cls: str) -> None:
    obj.attrs.create("MATLAB_class", np.bytes_(cls))


def _empty(parent: Any, name: str, cls: str) -> None:
    ds = parent.create_dataset(name, data=np.zeros(2, dtype=np.uint64))
    _set_class(ds, cls)
    ds.attrs.create("MATLAB_empty", np.uint8(1))


def _write_string(parent: Any, name: str, text: str) -> Any:
    if not text:
        _empty(parent, name, "char")
        return parent[name]
    codes = np.frombuffer(text.encode("utf-16-le"), dtype=np.uint16).reshape(-1, 1)  # 1 x L in MATLAB
    ds = parent.create_dataset(name, data=codes)
    _set_class(ds, "char")
    ds.attrs.create("MATLAB_int_decode", np.int32(2))
    return ds


def _write_value(parent: Any, name: str, value: Any, refs: Any) -> None:
    import h5py

    if isinstance(value, dict):
        grp = parent.create_group(name)
        _set_class(grp, "struct")
        fields = np.empty(len(value), dtype=h5py.vlen_dtype(np.dtype("S1")))
        for i, key in enumerate(value):
            fields[i] = np.array(list(key.encode("ascii")), dtype="S1") if key else np.array([], dtype="S1")
        grp.attrs.create("MATLAB_fields", fields, dtype=h5py.vlen_dtype(np.dtype("S1")))
        for key, item in value.items():
            _write_value(grp, key, item, refs)
        return
    if isinstance(value, str):
        _write_string(parent, name, value)
        return
    arr = np.asarray(value)
    if arr.dtype == object or arr.dtype.kind in "US":  # a column cell array of strings
        items = [str(v) for v in arr.ravel()]
        if not items:
            _empty(parent, name, "cell")
            return
        ref_list = []
        for item in items:
            key = f"r{len(refs)}"
            ref_list.append(_write_string(refs, key, item).ref)
        ds = parent.create_dataset(name, data=np.array([ref_list], dtype=h5py.ref_dtype))
        _set_class(ds, "cell")
        return
    if arr.dtype.kind == "b":
        data = arr.astype(np.uint8)
        cls = "logical"
    else:
        data = arr
        cls = _CLASSES.get(arr.dtype.str[1:], "")
        if not cls:
            raise TypeError(f"{name}: no MATLAB class for dtype {arr.dtype}")
    if data.size == 0:
        _empty(parent, name, cls)
        return
    shaped = data.reshape(1, -1) if data.ndim <= 1 else data.T  # N x 1 column in MATLAB
    ds = parent.create_dataset(name, data=shaped, compression="gzip" if data.size > 1024 else None)
    _set_class(ds, cls)
    if cls == "logical":
        ds.attrs.create("MATLAB_int_decode", np.int32(1))


def write_mat73(path: str | Path, variables: dict[str, Any]) -> None:
    """Write ``variables`` (name -> value) as a MAT v7.3 file at ``path``."""
    import h5py

    path = Path(path)
    with h5py.File(path, "w", userblock_size=512, libver="earliest") as f:
        refs = f.create_group("#refs#")
        for name, value in variables.items():
            _write_value(f, name, value, refs)
    with path.open("r+b") as fh:
        fh.write(_header())
