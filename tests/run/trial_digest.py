"""A digest of a trial file's content: every dataset (name, dtype, shape, bytes) and every
attribute (name and value) of every group, in sorted order; the attributes that change from run
to run (when and by which version it was made, when it was last flushed, where its protocol lay)
are left out. Two files with one digest hold the same data, whatever their compression or
chunking."""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import h5py
import numpy as np

#: attributes that differ between two runs of one trial
VOLATILE = frozenset({"created_utc", "software_version", "protocol_path", "last_flush_unix_s"})


def _value_bytes(value: Any) -> bytes:
    if isinstance(value, bytes):
        return value
    if isinstance(value, str):
        return value.encode()
    arr = np.asarray(value)
    if arr.dtype.kind in "OSU":
        return repr(arr.tolist()).encode()
    return arr.dtype.str.encode() + repr(arr.shape).encode() + arr.tobytes()


def trial_digest(path: Path, skip_attrs: Iterable[str] = VOLATILE, only: Iterable[str] | None = None) -> str:
    """SHA-256 of the file's datasets and attributes (``only``: these object names alone)."""
    skip = set(skip_attrs)
    keep = set(only) if only is not None else None
    h = hashlib.sha256()
    with h5py.File(path, "r", locking=False) as f:
        names: list[str] = ["/"]
        f.visit(names.append)
        for name in sorted(names):
            if keep is not None and name != "/" and name not in keep:
                continue
            obj = f[name]
            h.update(f"\0{name}".encode())
            if isinstance(obj, h5py.Dataset):
                data = obj[()]
                h.update(f"{data.dtype.str}{data.shape}".encode())
                h.update(_value_bytes(data))
            for key in sorted(obj.attrs):
                if key in skip:
                    continue
                h.update(f"\1{key}=".encode())
                h.update(_value_bytes(obj.attrs[key]))
    return h.hexdigest()
