"""Stage 2 of identification (``exo_cli.twin.identify``): the simulation-based refinement
(``scipy.optimize.least_squares``) of the parameters the replay is most sensitive to, every
Jacobian one batch of the simulated plant replaying the recorded motion; cluster-robust
intervals with the held values' moves."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from exo_cli.twin.assembly import params_of
from exo_cli.twin.intervals import HELD, _cluster_robust, _t95
from exo_cli.twin.regressions import SERIES_AT_N, series_stiffness
from exo_cli.twin.replay import (
    Recording,
    _zero_phase_lowpass,
    cycle_mask,
    mean_plant,
    simulate,
)

if TYPE_CHECKING:
    from exo_cli.twin.identify import Split


@dataclass
class Vector:
    """The refined parameters as a vector (log scale) and back to dotted [plant] keys."""

    names: tuple[str, ...]
    to_flat: Callable[[np.ndarray], dict[str, float]]


# --- stage 2: simulation-based refinement --------------------------------------------------------
#: refined in the simulation (log scale): what the replay is most sensitive to and the
#: regressions see least directly
REFINE = (
    "s_in",
    "s_out",
    "coulomb",
    "damping_n_s_per_m",
    "slip_m",
    "k_low_scaled_n_per_m",
    "stiffening_scaled_per_m",
    "payout_m_per_rad",
    "c0_m",
    "cable_stiffness_n_per_m",
)
#: held around the refinement: each is set to the two ends of design/plant.md's range (as log
#: factors of its nominal value), and how far that moves the refined values is added to their
#: intervals. The ends, not a slope at nominal: the viscous friction's range (1e-4 to 1e-3
#: N m s/rad) reaches 3.3 x its nominal, where a slope at nominal on the log scale says half the
#: move, and the Coulomb friction, which takes up what the held viscous friction leaves, fell
#: outside its interval on 6 of 20 plants drawn across the ranges, every time a plant with
#: 2-3 x the nominal viscous friction (benchmarks/bench_recovery.py --seeds 30 ... 49, 2026-12-15)
NUISANCE = {k: (math.log(lo / nom), math.log(hi / nom)) for k, (nom, (lo, hi)) in HELD.items()}
_HELD_NOTE = "the held IMU latency, viscous friction and current loop at the ends of their ranges"
#: refined on a linear scale (x = value / scale; the others on a log scale): they may be negative
_LINEAR = {"c0_m": 1e-3}
#: the refinement's bounds, as a factor either side of the start (3 unless given): the Coulomb
#: friction's intercept regression is the least precise start
_WIDTH = {"coulomb": 5.0, "cable_stiffness_n_per_m": 2.0}
#: the simulation-refined intervals are never narrower than this fraction either side: the
#: largest error of a refined value outside its cluster-robust interval on plants drawn across
#: design/plant.md's ranges (benchmarks/bench_recovery.py --seeds 22 23 24 25 26, 2026-12-15:
#: 2.2-2.5 % for the pay-out, series stiffness, interface stiffness and damping; the slip
#: distance's 4.4 % is left outside)
_REFINED_FLOOR = 0.03
#: the start of the Coulomb friction is kept inside design/plant.md's range widened by 2 either side
_COULOMB_START = (0.005, 0.1)
_REF_SIGNALS = ("motor_current", "motor_velocity", "force", "motor_position")
_DECIMATE = 10


def _recorded_parts(rec: Recording) -> dict[str, np.ndarray]:
    """The recording's signals as :func:`_residual_parts` compares them (``_lp``)."""
    return {name: _lp(rec.signals[name], rec.rate_hz) for name in _REF_SIGNALS}


def _residual_parts(
    rec: Recording,
    sim_signals: dict[str, np.ndarray],
    mask: np.ndarray,
    scales: dict[str, float],
    recorded: dict[str, np.ndarray],
) -> np.ndarray:
    """A replay's residual against ``rec`` on ``mask``, signal by signal (``_REF_SIGNALS``), both
    low-passed; ``recorded``: the recording's side, :func:`_recorded_parts` (the same for every
    candidate: ``refine`` filters it once per file, not once per replay)."""
    parts = []
    n = mask.size
    for name in _REF_SIGNALS:
        y = recorded[name]
        yh = np.zeros(n)
        r = sim_signals[name]
        yh[: min(n, r.size)] = r[:n]
        yh = _lp(yh, rec.rate_hz)
        parts.append(((yh - y) / scales[name])[mask])
    return np.concatenate(parts)


def _lp(x: np.ndarray, rate: float) -> np.ndarray:
    """The refinement compares the signals below 10 Hz: above, the recording holds the loop's
    noise, which no replay can reproduce sample for sample."""
    return _zero_phase_lowpass(np.asarray(x, dtype=np.float64), 10.0 / rate)


def difference_columns(
    run: Callable[[list[np.ndarray]], list[np.ndarray]],
    x: np.ndarray,
    step: float,
    stopped: Callable[[np.ndarray], bool],
) -> np.ndarray:
    """Forward differences of the residuals ``run`` gives at ``x`` (``x`` and its forward points
    in one batch), each whose forward point ``stopped`` (the supervisor stopped its replay) taken
    backward instead (a second batch): a stopped replay's residual is the supervisor's, not the
    plant's, and would make its column, and the interval, a cliff's (seed 15 of the recovery
    draw: a Coulomb friction 3 % under where the force cross-check stops the replay)."""
    eye = np.eye(len(x))
    pts = [x] + [x + step * eye[i] for i in range(len(x))]
    vals = run(pts)
    cols = [(p - vals[0]) / step for p in vals[1:]]
    back = [i for i in range(len(x)) if stopped(pts[i + 1]) and not stopped(x)]
    if back:
        behind = run([x - step * eye[i] for i in back])
        for i, v in zip(back, behind, strict=True):
            cols[i] = (vals[0] - v) / step
    return np.column_stack(cols)


def refine(
    recs: Sequence[Recording],
    splits: Sequence[Split],
    start: dict[str, float],
    *,
    max_nfev: int = 6,
    alternatives: Sequence[Mapping[str, float]] = (),
) -> tuple[dict[str, float], dict[str, tuple[float, float]], int]:
    """Least squares on the training cycles of every file, each evaluation of the Jacobian one
    batch of ``len(REFINE) + 1`` replays, from the best of ``start`` and its ``alternatives``
    (``start`` with some values replaced), all replayed in one batch first: a regression's value
    can put the replay where the supervisor stops it, and no gradient leads out of a stopped
    replay. The slack moves with the zero-stretch offset (both are the pulley's position against
    the cable's). Returns the refined values, their 95 % intervals (cluster-robust over cycles)
    and the number of batch evaluations."""
    from scipy.optimize import least_squares

    names = REFINE

    def to_x(k: str, v: float) -> float:
        return v / _LINEAR[k] if k in _LINEAR else math.log(v)

    def from_x(k: str, x: float) -> float:
        return x * _LINEAR[k] if k in _LINEAR else math.exp(x)

    x0 = np.array([to_x(k, start[k]) for k in names])
    step = 0.03
    horizon = []
    masks = []
    scales = []
    clusters = []
    for rec, sp in zip(recs, splits, strict=True):
        cyc = np.asarray(rec.signals["cycle"])
        last = max(sp.train)
        end = int(np.flatnonzero(cyc == last)[-1]) + 1
        horizon.append(end)
        m = cycle_mask(cyc, sp.train)
        m[end:] = False
        keep = np.zeros_like(m)
        keep[np.flatnonzero(m)[::_DECIMATE]] = True
        masks.append(keep)
        scales.append({k: float(np.std(rec.signals[k][m])) or 1.0 for k in _REF_SIGNALS})
        clusters.append(np.tile(cyc[keep], len(_REF_SIGNALS)))
    recorded = [_recorded_parts(rec) for rec in recs]
    cache: dict[bytes, np.ndarray] = {}
    stopped: set[bytes] = set()  # the candidates whose replay the supervisor stopped
    evals = [0]

    nuis_keys = tuple(NUISANCE)

    def run(xs: list[np.ndarray]) -> list[np.ndarray]:
        """Residuals at each x; an x longer than ``names`` carries log-factors of the nuisances
        (a shorter one runs them at nominal, as an x with zero factors would)."""
        todo = [x for x in xs if x.tobytes() not in cache]
        if todo:
            evals[0] += 1
            cands = []
            for x in todo:
                d = {**start, **{k: from_x(k, float(v)) for k, v in zip(names, x[: len(names)], strict=True)}}
                if "c0_m" in names and "slack_m" in start:
                    d["slack_m"] = start["slack_m"] + d["c0_m"] - start["c0_m"]
                for j, k in enumerate(nuis_keys):
                    d[k] = HELD[k][0] * (math.exp(float(x[len(names) + j])) if len(x) > len(names) else 1.0)
                cands.append(params_of(d))
            per_file = []
            for rec, end, mask, sc, rl in zip(recs, horizon, masks, scales, recorded, strict=True):
                sims = simulate(rec, [mean_plant(c) for c in cands], n_ticks=end)
                per_file.append([_residual_parts(rec, sm.signals, mask, sc, rl) for sm in sims])
                for x, sm in zip(todo, sims, strict=True):
                    if sm.stop_reason:
                        stopped.add(x.tobytes())
            for j, x in enumerate(todo):
                cache[x.tobytes()] = np.concatenate([pf[j] for pf in per_file])
        return [cache[x.tobytes()] for x in xs]

    def columns(x: np.ndarray) -> np.ndarray:
        return difference_columns(run, x, step, lambda p: p.tobytes() in stopped)

    def fun(x: np.ndarray) -> np.ndarray:
        # x alone: the perturbed points are run when the Jacobian is asked for there (least
        # squares asks at accepted steps only; a batch costs its plants, however they are grouped)
        return run([x])[0]

    def jac(x: np.ndarray) -> np.ndarray:
        return columns(x)

    if alternatives:
        xs = [x0] + [np.array([to_x(k, {**start, **alt}[k]) for k in names]) for alt in alternatives]
        costs = [float(np.sum(v**2)) for v in run(xs)]
        x0 = xs[int(np.argmin(costs))]
    width = np.array([2.0 if k in _LINEAR else math.log(_WIDTH.get(k, 3.0)) for k in names])  # +-2 mm, or x/3 to x3
    lo = x0 - width
    hi = x0 + width
    r = least_squares(fun, x0, jac=jac, bounds=(lo, hi), max_nfev=max_nfev, x_scale=1.0, diff_step=step)
    x = r.x
    # the Jacobian at the fit (its points already run by the last step of least squares), then
    # the residuals with each nuisance at either end of its range (NUISANCE), in one batch
    J = columns(x)
    res = run([x])[0]
    eye = np.eye(len(nuis_keys))
    ends = [np.concatenate([x, e * eye[j]]) for j, k in enumerate(nuis_keys) for e in NUISANCE[k]]
    jtj_inv, cov, n_cl = _cluster_robust(J, res, np.concatenate(clusters))
    # how far each nuisance at either end of its range moves the fit (a Gauss-Newton step from
    # the fit with the nuisance there): the larger of the two ends, per nuisance (n_nuis x n)
    moves = jtj_inv @ J.T @ np.array([r_ - res for r_ in run(ends)]).T
    # an end whose replay the supervisor stopped is not a plant the recording came from
    moves[:, [e.tobytes() in stopped for e in ends]] = 0.0
    shift = np.max(np.abs(moves).reshape(len(x), len(nuis_keys), 2), axis=2).T
    half = np.sqrt(_t95(n_cl) ** 2 * np.maximum(np.diag(cov), 0.0) + np.sum(shift**2, axis=0))
    values = {k: from_x(k, float(x[i])) for i, k in enumerate(names)}
    # a parameter the data do not tell (a Jacobian column near zero) gets an unbounded interval:
    # capped where exp still holds it (it reads as not told)
    half = np.minimum(np.nan_to_num(half, nan=50.0, posinf=50.0), 50.0)
    # the cluster-robust interval holds the cycles' spread only, not the bias of what the fit
    # holds nominal (the split of the lumped values, the IMU's fusion error): never narrower
    # than _REFINED_FLOOR either side on the log-scale values
    half = np.maximum(half, np.array([0.0 if k in _LINEAR else math.log1p(_REFINED_FLOOR) for k in names]))
    ci = {k: (from_x(k, float(x[i] - half[i])), from_x(k, float(x[i] + half[i]))) for i, k in enumerate(names)}
    # the series stiffness (what the data tell best) by the delta method from the interface and
    # the cable, the nuisances' moves included
    stiff = ("k_low_scaled_n_per_m", "stiffening_scaled_per_m", "cable_stiffness_n_per_m")
    if all(k in names for k in stiff):
        ia, ib, ik = (names.index(k) for k in stiff)

        def series(xv: np.ndarray, f_: float) -> float:
            return series_stiffness(math.exp(xv[ia]), math.exp(xv[ib]), math.exp(xv[ik]), f_)

        for f_ in SERIES_AT_N:
            h = 1e-4
            gx = np.zeros(len(x))
            for i in (ia, ib, ik):
                e = np.zeros(len(x))
                e[i] = h
                gx[i] = (series(x + e, f_) - series(x - e, f_)) / (2 * h)
            g_n = np.max(np.abs(gx @ moves).reshape(len(nuis_keys), 2), axis=1)
            var = _t95(n_cl) ** 2 * float(gx @ cov @ gx) + float(np.sum(g_n**2))
            v = series(x, f_)
            name = f"series_stiffness_{int(f_)}n"
            values[name] = v
            sd_ = max(math.sqrt(var), _REFINED_FLOOR * v)
            ci[name] = (v - sd_, v + sd_)
    return values, ci, evals[0]
