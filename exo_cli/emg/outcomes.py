"""EMG outcomes per cycle, channel and phase (design/emg.md "Processing"; design/metrics.md EMG).

Pure functions on an envelope already computed (:mod:`exo_cli.emg.process`): normalised to
%MVC when an MVC reference is known, else in microvolts, with the names saying which (never
mixed): ``mean_pct_mvc``, ``peak_pct_mvc`` (max of the envelope), ``apdf_p10``, ``apdf_p50``,
``apdf_p90`` (percentiles of the envelope's samples: static, median and peak levels, Jonsson
1982; in %MVC) and ``iemg_pct_mvc_s`` (the envelope's integral over the phase, %MVC s); in uV:
``mean_uv``, ``peak_uv``, ``apdf_p10_uv``, ``apdf_p50_uv``, ``apdf_p90_uv``, ``iemg_uv_s``.
Phases: ``flexion`` (phase 0), ``extension`` (phase 1), ``cycle`` (both).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

PHASES: tuple[tuple[str, tuple[int, ...]], ...] = (("flexion", (0,)), ("extension", (1,)), ("cycle", (0, 1)))
NAMES_PCT = ("mean_pct_mvc", "peak_pct_mvc", "apdf_p10", "apdf_p50", "apdf_p90", "iemg_pct_mvc_s")
NAMES_UV = ("mean_uv", "peak_uv", "apdf_p10_uv", "apdf_p50_uv", "apdf_p90_uv", "iemg_uv_s")


def names(normalised: bool) -> tuple[str, ...]:
    return NAMES_PCT if normalised else NAMES_UV


def map_to_ticks(
    emg_time_s: NDArray[np.floating], tick_time_s: NDArray[np.floating], rate_hz: float
) -> NDArray[np.intp]:
    """For each EMG sample, the control tick it falls in (-1 outside the trial's ticks)."""
    t = np.asarray(tick_time_s, dtype=float)
    idx = np.searchsorted(t, np.asarray(emg_time_s, dtype=float), side="right") - 1
    inside = (idx >= 0) & (np.asarray(emg_time_s) < t[-1] + 1.0 / rate_hz) if t.size else np.zeros(idx.shape, bool)
    return np.where(inside, idx, -1).astype(np.intp)


def _finite(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None  # an empty phase: no value (JSON has no NaN)


def _stats(x: NDArray[np.float64], fs_hz: float) -> NDArray[np.float64]:
    """(6, C): mean, peak, p10, p50, p90, integral of the samples x (N x C)."""
    if x.shape[0] == 0:
        return np.full((6, x.shape[1]), np.nan)
    p = np.percentile(x, [10, 50, 90], axis=0)
    return np.vstack([x.mean(axis=0), x.max(axis=0), p, x.sum(axis=0) / fs_hz])


def cycle_outcomes(
    env: NDArray[np.floating],
    fs_hz: float,
    cycle: NDArray[np.integer],
    phase: NDArray[np.integer],
    cycle_ids: Sequence[int],
    labels: Sequence[str],
    normalised: bool,
) -> list[dict[str, dict[str, dict[str, float | None]]]]:
    """Per cycle of ``cycle_ids``: ``{label: {phase: {name: value}}}``; ``cycle``/``phase`` give
    each envelope sample's cycle and phase (-1 outside)."""
    e = np.asarray(env, dtype=float)
    cyc, ph = np.asarray(cycle), np.asarray(phase)
    keys = names(normalised)
    out = []
    order = np.argsort(cyc, kind="stable")
    sorted_c = cyc[order]
    for cid in cycle_ids:
        lo, hi = np.searchsorted(sorted_c, [cid, cid + 1])
        rows = order[lo:hi]
        per: dict[str, dict[str, dict[str, float | None]]] = {label: {} for label in labels}
        for pname, codes in PHASES:
            sel = rows[np.isin(ph[rows], codes)]
            st = _stats(e[np.sort(sel)], fs_hz)
            for c, label in enumerate(labels):
                per[label][pname] = {k: _finite(st[i, c]) for i, k in enumerate(keys)}
        out.append(per)
    return out


def summarise(per_cycle: Sequence[dict[str, dict[str, dict[str, float | None]]]]) -> dict[str, Any]:
    """Mean and SD (ddof 1; None for a single cycle) over cycles: ``{label: {phase: {name:
    {"mean", "sd"}}}}``."""
    if not per_cycle:
        return {}
    out: dict[str, Any] = {}
    for label, phases in per_cycle[0].items():
        out[label] = {}
        for pname, values in phases.items():
            out[label][pname] = {}
            for k in values:
                v = np.array([np.nan if c[label][pname][k] is None else c[label][pname][k] for c in per_cycle])
                v = v[np.isfinite(v)]
                out[label][pname][k] = {
                    "mean": float(v.mean()) if v.size else None,
                    "sd": float(v.std(ddof=1)) if v.size > 1 else None,
                }
    return out


def reduction_pct(assisted: float | None, unassisted: float | None) -> float | None:
    """100 (1 - assisted / unassisted): the relative reduction (design/emg.md's predicted one
    and the measured one alike); None when undefined."""
    if assisted is None or unassisted is None or not np.isfinite(assisted) or not unassisted or unassisted <= 0:
        return None
    return float(100.0 * (1.0 - assisted / unassisted))
