"""Helpers shared by the metric modules: array-or-DataFrame inputs and JSON-safe numbers."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    import pandas as pd

FloatArray = NDArray[np.float64]

#: the /signals channels the analysis reads (design/metrics.md uses no others)
ANALYSIS_CHANNELS: tuple[str, ...] = (
    "time",
    "trunk_angle",
    "force_ref",
    "force",
    "motor_current",
    "cycle",
    "force_ref_law",  # rmse_law_n, where the file has it (trial-format.md)
)


def is_frame(data: object) -> bool:
    """True for a pandas DataFrame (checked without importing pandas)."""
    return hasattr(data, "columns") and hasattr(data, "attrs") and hasattr(data, "loc")


def analysed_rows(df: pd.DataFrame) -> NDArray[np.bool_]:
    """Rows of a trial DataFrame that the metrics use: samples inside cycles (``cycle >= 0``,
    design/metrics.md), and only complete cycles when ``df.attrs["complete_cycles"]`` says which
    (as :func:`exo_cli.analysis.load_dataframe` does)."""
    if "cycle" not in df.columns:
        return np.ones(len(df), dtype=bool)
    cycle = df["cycle"].to_numpy()
    mask: NDArray[np.bool_] = cycle >= 0
    complete = df.attrs.get("complete_cycles")
    if complete is not None:
        mask &= np.isin(cycle, np.asarray(list(complete), dtype=np.int64))
    return mask


def columns(data: Any, rest: Sequence[Any], names: Sequence[str]) -> list[FloatArray]:
    """Resolve the inputs of a metric function called either as ``f(df)`` or ``f(a, b, ...)``.

    ``data`` is a DataFrame (its analysed rows of columns ``names`` are used) or the first array;
    ``rest`` holds the other arrays (``None`` when called with a DataFrame)."""
    if is_frame(data):
        if any(r is not None for r in rest):
            raise TypeError("pass either one DataFrame or arrays, not both")
        missing = [n for n in names if n not in data.columns]
        if missing:
            raise KeyError(f"the DataFrame has no column {', '.join(repr(m) for m in missing)}")
        rows = analysed_rows(data)
        return [np.asarray(data[n].to_numpy()[rows], dtype=np.float64) for n in names]
    arrays = [data, *rest]
    if any(a is None for a in arrays):
        raise TypeError(f"expected arrays for {', '.join(names)} (or one DataFrame)")
    out = [np.asarray(a, dtype=np.float64).ravel() for a in arrays]
    n = out[0].shape[0]
    if any(a.shape[0] != n for a in out):
        raise ValueError("the arrays must have equal length")
    return out


def as_array(x: ArrayLike) -> FloatArray:
    return np.asarray(x, dtype=np.float64).ravel()


def num(x: float | np.floating[Any] | None) -> float | None:
    """A JSON-safe number: ``None`` for NaN, inf or missing (JSON has no NaN)."""
    if x is None:
        return None
    value = float(x)
    return value if math.isfinite(value) else None
