"""Trial health (design/metrics.md "Trial health", always reported): samples, duration, complete
cycles, ``status``, events; on rig trials the control-period summary (median, p99, p99.9, max)
and the count of late ticks."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from exo_cli.analysis._common import num

if TYPE_CHECKING:
    from exo_cli.trial.reader import Trial


def timing_summary(
    period_s: np.ndarray,
    rate_hz: float,
    lateness_s: np.ndarray | None = None,
) -> dict[str, Any]:
    """Control-period statistics of a rig trial (trial-format.md ``/timing``).

    A tick is *late* when it started more than one nominal period after its deadline
    (``lateness > 1 / rate_hz``); without a ``lateness`` channel, when its period exceeded two
    nominal periods (it started one period late relative to the previous tick)."""
    p = np.asarray(period_s, dtype=np.float64)
    p = p[np.isfinite(p) & (p > 0)]  # the first tick has no previous one
    dt = 1.0 / rate_hz if rate_hz > 0 else float("nan")
    if lateness_s is not None and np.asarray(lateness_s).size:
        late = int(np.count_nonzero(np.asarray(lateness_s) > dt))
    else:
        late = int(np.count_nonzero(p > 2.0 * dt))
    if p.size == 0:
        return {
            "period_median_s": None,
            "period_p99_s": None,
            "period_p99_9_s": None,
            "period_max_s": None,
            "late_ticks": late,
        }
    q = np.percentile(p, [50.0, 99.0, 99.9])
    return {
        "period_median_s": num(q[0]),
        "period_p99_s": num(q[1]),
        "period_p99_9_s": num(q[2]),
        "period_max_s": num(np.max(p)),
        "late_ticks": late,
    }


def trial_health(trial: Trial, complete_ids: list[int], incomplete_ids: list[int]) -> dict[str, Any]:
    """The health block of one trial file."""
    time = trial.signals["time"]
    n = int(time.shape[0])
    rate = float(trial.attrs.get("rate_hz", 0.0) or 0.0)
    out: dict[str, Any] = {
        "samples": n,
        "duration_s": num(float(time[-1] - time[0]) + (1.0 / rate if rate > 0 else 0.0)) if n else 0.0,
        "complete_cycles": len(complete_ids),
        "incomplete_cycles": incomplete_ids,
        "status": trial.status,
        "abort_reason": str(trial.attrs.get("abort_reason", "")),
        "plant": str(trial.attrs.get("plant", "")),
        "control_mode": str(trial.attrs.get("control_mode", "")),
        "subject": str(trial.attrs.get("subject", "")),
        "rate_hz": num(rate),
        "events": [
            {"time_s": num(e.time_s), "tick": e.tick, "kind": e.kind, "message": e.message} for e in trial.events
        ],
    }
    if trial.timing is not None and "period" in trial.timing:
        out["timing"] = timing_summary(trial.timing["period"], rate, trial.timing.get("lateness"))
        if trial.timing_attrs:
            out["timing"]["file_attrs"] = {k: _plain(v) for k, v in trial.timing_attrs.items()}
    elif trial.attrs.get("plant") == "rig":
        out["timing"] = None
    return out


def _plain(value: Any) -> Any:
    """A JSON-friendly copy of an HDF5 attribute value."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, float | np.floating):
        return num(value)
    if isinstance(value, np.integer):
        return int(value)
    return value
