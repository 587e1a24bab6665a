"""The intervals of identification (``exo_cli.twin.identify``): the t interval over cycles,
the cluster-robust covariance of a least-squares fit (cycles as clusters), and the values held
nominal around the fits (``HELD``), whose ranges' ends are added to the intervals."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from exo_cli.plant.sim.params import SimParams, plant_spread

NOMINAL = SimParams()


def _t95(n: int) -> float:
    from scipy.stats import t

    return float(t.ppf(0.975, max(n - 1, 1)))


def _cluster_robust(J: np.ndarray, res: np.ndarray, clusters: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """(J'J)^-1, the cluster-robust covariance of a least-squares fit with Jacobian ``J`` and
    residuals ``res`` (the residuals of a cycle are strongly correlated, its cycles not; each
    sample's cycle in ``clusters``), and the number of clusters."""
    jtj_inv = np.linalg.pinv(J.T @ J)
    meat = np.zeros((J.shape[1], J.shape[1]))
    ids = np.unique(clusters)
    for c in ids:
        sel = clusters == c
        g = J[sel].T @ res[sel]
        meat += np.outer(g, g)
    return jtj_inv, jtj_inv @ meat @ jtj_inv * (ids.size / max(ids.size - 1, 1)), int(ids.size)


def _interval(pooled: float, per_cycle: Sequence[float]) -> tuple[float, float]:
    """95 % t interval around the pooled estimate from the spread of the per-cycle estimates."""
    v = np.asarray([x for x in per_cycle if np.isfinite(x)])
    if v.size < 2:
        return float("nan"), float("nan")
    half = _t95(v.size) * float(np.std(v, ddof=1)) / math.sqrt(v.size)
    return pooled - half, pooled + half


#: named estimates held at nominal around the fits but not known: (nominal, design/plant.md's
#: range), the range taken as +-2 SD
HELD: dict[str, tuple[float, tuple[float, float]]] = {
    "imu_latency_s": (NOMINAL.imu.latency_s, plant_spread("imu.latency_s")),  # 5-15 ms
    "viscous_nm_s_per_rad": (NOMINAL.motor.viscous_nm_s_per_rad, plant_spread("motor.viscous_nm_s_per_rad")),
    "current_bandwidth_hz": (NOMINAL.drive.current_bandwidth_hz, plant_spread("drive.current_bandwidth_hz")),
}
