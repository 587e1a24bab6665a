"""The numbers of an ``exo-analysis/1`` document that a round trip must keep, flattened."""

from __future__ import annotations

from typing import Any


def flatten(node: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(node, dict):
        out: dict[str, Any] = {}
        for k, v in node.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else k))
        return out
    if isinstance(node, list):
        out = {}
        for i, v in enumerate(node):
            out.update(flatten(v, f"{prefix}[{i}]"))
        return out
    return {prefix: node}


def metric_values(doc: dict[str, Any]) -> dict[str, Any]:
    """Pooled, per-file and per-cycle tracking, linearity and hysteresis (paths left out)."""
    keep: dict[str, Any] = {
        # the EMG stream (/streams, issue #27) is exported but not imported back from MAT/CSV
        "pooled": {k: v for k, v in doc["pooled"].items() if k != "emg"},
        "cycles": [
            {k: c[k] for k in ("cycle", "samples", "duration_s", "tracking", "hysteresis")} for c in doc["cycles"]
        ],
    }
    keep["files"] = [
        {k: f[k] for k in ("tracking", "linearity", "hysteresis", "complete_cycles")} for f in doc["files"]
    ]
    return flatten(keep)
