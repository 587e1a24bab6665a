"""Read named columns of a source recording: CSV (pandas), MAT v5 (scipy.io.loadmat) or MAT v7.3
(an HDF5 file, h5py). Each column comes back as a 1-D float64 array; any problem is one sentence
naming the file and the column (:class:`~exo_cli.io.ImportInputError`, exit status 2).

A column is a CSV header name or a MAT variable: a dotted path into structs (``signals.force``),
optionally with a 1-based ``index`` into a 2-D variable (a Simulink "To File" or scope matrix,
one signal per row or column): the index counts along the shorter axis.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from exo_cli.io import ImportInputError
from exo_cli.untrusted import (
    MAX_IMPORT_ELEMENTS,
    MAX_TEXT_BYTES,
    check_h5_dataset,
    check_mat_v5,
    check_text_file,
)


@dataclass(frozen=True)
class ColumnRef:
    """One column to read: its name in the source, an optional 1-based index, and what it is
    for (the map key, for messages)."""

    name: str
    index: int | None
    key: str


def column_key(ref: ColumnRef) -> str:
    """The key of a column in the dictionaries the readers return."""
    return f"{ref.name}#{ref.index}"


def _printable(name: str) -> str:
    """A name read from a file, safe in a one-line message (control characters escaped)."""
    return name if name.isprintable() else repr(name)


def _what(ref: ColumnRef) -> str:
    idx = f" (index {ref.index})" if ref.index is not None else ""
    return f"'{ref.name}'{idx} ({ref.key})"


def source_format(path: Path, declared: str) -> str:
    """``csv`` or ``mat``: the map's ``source.format``, else from the extension."""
    if declared != "auto":
        return declared
    ext = path.suffix.lower()
    if ext in (".csv", ".txt", ".tsv"):
        return "csv"
    if ext == ".mat":
        return "mat"
    raise ImportInputError(f"{path}: cannot tell the format from the extension '{ext}'; set source.format in the map.")


def read_csv_columns(
    path: Path, refs: Sequence[ColumnRef], *, delimiter: str, comment: str, units_row: bool
) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """The columns ``refs`` of a CSV file as float64, and the units row's entry for each (when
    ``units_row``). Empty cells read as NaN; any other non-number is refused."""
    import pandas as pd

    check_text_file(path, MAX_TEXT_BYTES, "CSV recording", ImportInputError)
    opts: dict[str, Any] = {"sep": delimiter, "comment": comment or None, "skipinitialspace": True}
    try:
        head = pd.read_csv(path, nrows=1 if units_row else 0, dtype=str, keep_default_na=False, **opts)
    except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError, ValueError) as err:
        raise ImportInputError(f"{path}: not a readable CSV file ({str(err).splitlines()[0]}).") from None
    header = [str(c).strip() for c in head.columns]
    for ref in refs:
        if ref.index is not None:
            raise ImportInputError(f"{path}: column {_what(ref)}: index is for MAT variables, not CSV columns.")
        if ref.name not in header:
            shown = ", ".join(repr(h) for h in header[:20]) + (", ..." if len(header) > 20 else "")
            raise ImportInputError(f"{path}: has no column '{ref.name}' ({ref.key}); its columns are {shown}.")
    units: dict[str, str] = {}
    if units_row:
        if len(head) == 0:
            raise ImportInputError(f"{path}: the map says a row of units follows the header, but the file ends there.")
        row = {str(c).strip(): str(v).strip() for c, v in head.iloc[0].items()}
        units = {column_key(ref): row[ref.name] for ref in refs}
    names = sorted({ref.name for ref in refs})
    try:
        frame = pd.read_csv(
            path,
            usecols=lambda c: str(c).strip() in names,
            skiprows=[1] if units_row else None,
            engine="c",
            **opts,
        )
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as err:
        raise ImportInputError(f"{path}: not a readable CSV file ({str(err).splitlines()[0]}).") from None
    frame.columns = [str(c).strip() for c in frame.columns]
    out: dict[str, np.ndarray] = {}
    first_data_line = 3 if units_row else 2
    for ref in refs:
        if column_key(ref) in out:
            continue
        col = frame[ref.name]
        if col.dtype.kind in "biuf":  # parsed as numbers by the C reader (empty cells: NaN)
            out[column_key(ref)] = col.to_numpy(dtype=np.float64)
            continue
        text = col.astype(str).str.strip()
        values = pd.to_numeric(text, errors="coerce").to_numpy(dtype=np.float64)
        blank = col.isna().to_numpy() | text.str.lower().isin(["", "nan", "na"]).to_numpy()
        bad = np.flatnonzero(np.isnan(values) & ~blank)
        if bad.size:
            i = int(bad[0])
            raise ImportInputError(
                f"{path}: column '{ref.name}' ({ref.key}) has a value that is not a number at data row {i + 1} "
                f"(line {i + first_data_line} without comments): {text.iloc[i][:40]!r}."
            )  # repr: a quoted field can hold a line break, and the refusal stays one line
        out[column_key(ref)] = values
    return out, units


def _pick(value: Any, ref: ColumnRef, path: Path, transposed: bool) -> np.ndarray:
    """A 1-D float array from a MAT value (``transposed``: an HDF5 v7.3 array, stored column-major)."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "biuf":
        hint = (
            "; MATLAB objects (timeseries, table) cannot be read outside MATLAB: save their .Time and .Data as arrays"
            if arr.dtype.kind in "OV"
            else ""
        )
        raise ImportInputError(f"{path}: variable {_what(ref)} is not a numeric array (it is {arr.dtype}){hint}.")
    arr = np.squeeze(arr)
    if arr.ndim == 0:
        raise ImportInputError(f"{path}: variable {_what(ref)} is a single number, not a signal.")
    if arr.ndim == 1:
        if ref.index is not None and ref.index != 1:
            raise ImportInputError(f"{path}: variable {_what(ref)} is a vector; index {ref.index} does not exist.")
        return arr.astype(np.float64)
    if arr.ndim > 2:
        raise ImportInputError(f"{path}: variable {_what(ref)} has {arr.ndim} dimensions; a signal has one.")
    if ref.index is None:
        rows, cols = arr.shape[::-1] if transposed else arr.shape
        raise ImportInputError(
            f"{path}: variable {_what(ref)} is a {rows}x{cols} matrix; give index (1-based) for the signal in it."
        )
    axis = int(np.argmin(arr.shape))
    if ref.index > arr.shape[axis]:
        raise ImportInputError(
            f"{path}: variable {_what(ref)}: index {ref.index} beyond its {arr.shape[axis]} signals."
        )
    picked: np.ndarray = np.take(arr, ref.index - 1, axis=axis).astype(np.float64)
    return picked


def read_mat_columns(path: Path, refs: Sequence[ColumnRef]) -> tuple[dict[str, np.ndarray], str]:
    """The variables ``refs`` of a MAT file as float64 vectors, and the format read (``mat-v5``
    or ``mat-v7.3``)."""
    import h5py

    if h5py.is_hdf5(path):
        return _read_mat73(path, refs), "mat-v7.3"
    import scipy.io

    tops = sorted({ref.name.split(".")[0] for ref in refs})
    check_mat_v5(path, tops, ImportInputError)  # declared sizes bounded before loadmat allocates
    try:
        data = scipy.io.loadmat(path, variable_names=tops, simplify_cells=True)
    except Exception as err:  # scipy raises many kinds for a file that is not MAT
        raise ImportInputError(f"{path}: not a MAT file scipy.io can read ({str(err).splitlines()[0]}).") from None
    for ref in refs:
        if ref.name.split(".")[0] not in data:
            shown = ", ".join(_printable(name) for name in sorted(n for n, _shape, _cls in scipy.io.whosmat(path))[:20])
            raise ImportInputError(f"{path}: has no variable '{ref.name}' ({ref.key}); its variables are {shown}.")
    out: dict[str, np.ndarray] = {}
    for ref in refs:
        node: Any = data
        for part in ref.name.split("."):
            if not isinstance(node, dict) or part not in node:
                raise ImportInputError(f"{path}: has no variable '{ref.name}' ({ref.key}): no field '{part}'.")
            node = node[part]
        out[column_key(ref)] = _pick(node, ref, path, transposed=False)
    return out, "mat-v5"


def _read_mat73(path: Path, refs: Sequence[ColumnRef]) -> dict[str, np.ndarray]:
    import h5py

    out: dict[str, np.ndarray] = {}
    try:
        f = h5py.File(path, "r", locking=False)
    except OSError as err:
        raise ImportInputError(f"{path}: an HDF5 (MAT v7.3) file that cannot be opened ({err}).") from None
    with f:
        for ref in refs:
            try:
                value = _mat73_value(f, path, ref)
            except (OSError, KeyError, ValueError, TypeError, RuntimeError) as err:  # damaged HDF5 content
                raise ImportInputError(f"{path}: variable {_what(ref)} cannot be read ({err}).") from None
            out[column_key(ref)] = _pick(value, ref, path, transposed=True)
    return out


def _mat73_value(f: Any, path: Path, ref: ColumnRef) -> Any:
    """The array of variable ``ref`` of an open MAT v7.3 file, bounded before it is read."""
    import h5py

    node: Any = f
    for part in ref.name.split("."):
        if not isinstance(node, h5py.Group) or part not in node:
            shown = ", ".join(_printable(k) for k in f if not k.startswith("#"))
            raise ImportInputError(f"{path}: has no variable '{ref.name}' ({ref.key}); its variables are {shown}.")
        node = node[part]
    if not isinstance(node, h5py.Dataset):
        raise ImportInputError(f"{path}: variable {_what(ref)} is a struct, not an array.")
    if node.dtype.kind not in "biuf":  # refused before reading: variable-length data can hang HDF5 on a damaged file
        raise ImportInputError(f"{path}: variable {_what(ref)} is not a numeric array (it is {node.dtype}).")
    check_h5_dataset(node, path, ref.name, max_elements=MAX_IMPORT_ELEMENTS, error=ImportInputError)
    return node[()]
