"""The drive's fit (``exo_cli.twin.identify``): the velocity loop's bandwidth, the round-trip
delay and its command side's share, from batched simulated drives fed the recorded commands."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np

from exo_cli.plant.base import C_CURRENT_REF, C_MODE, C_VELOCITY_REF, S_MOTOR_CURRENT, S_MOTOR_VELOCITY
from exo_cli.plant.sim import kernel as PK
from exo_cli.plant.sim.params import SimParams
from exo_cli.twin.assembly import params_of
from exo_cli.twin.intervals import HELD, _cluster_robust, _t95
from exo_cli.twin.replay import (
    Recording,
    cycle_mask,
    mean_plant,
)


def drive_replay(rec: Recording, params: Sequence[SimParams], n_ticks: int) -> np.ndarray:
    """The recorded commands (mode, velocity and current references) sent to a batch of simulated
    drives, the recorded motion driving the wearer: the motor velocity and current each would
    measure (batch x 2 x ticks: velocity, current), each plant's mean (:func:`mean_plant`: a
    drawn current noise would pull the fit towards the delay whose interpolation smooths it
    most). The controller is left out, so their fast part is the drive's response to the
    recorded reference, sample for sample, and not the loop's noise."""
    from exo_cli.plant.base import new_commands, new_sensors
    from exo_cli.plant.sim.plant import SimElement, SimPlant
    from exo_cli.twin.replay import motion_table

    timing = rec.protocol.body.timing
    n = min(n_ticks, rec.n)
    plant = SimPlant(
        [SimElement(mean_plant(p), rec.subject.motion, 0, 0) for p in params],
        timing,
        recorded=np.stack([motion_table(rec, p.imu.latency_s, p.imu.rate_hz) for p in params]),
    )
    s = rec.signals
    mode = np.asarray(s.get("drive_mode", np.ones(rec.n)), dtype=np.float64)
    mode = np.where(mode < 0, 0.0, mode)
    vref = np.asarray(s["velocity_ref"], dtype=np.float64)
    cref = np.asarray(s["current_ref"], dtype=np.float64)
    sensors, commands = new_sensors(len(params)), new_commands(len(params))
    out = np.zeros((len(params), 2, n))
    arrays = plant.kernel_arrays()
    if arrays is not None:  # every tick in one compiled call: the same kernel calls, in the same order
        _playback(arrays, mode, vref, cref, sensors, commands, out)
        return out
    for k in range(n):
        plant.read(sensors)
        out[:, 0, k] = sensors[:, S_MOTOR_VELOCITY]
        out[:, 1, k] = sensors[:, S_MOTOR_CURRENT]
        commands[:, C_MODE] = mode[k]
        commands[:, C_VELOCITY_REF] = vref[k]
        commands[:, C_CURRENT_REF] = cref[k]
        plant.command(commands)
        plant.advance()
    return out


@nb.njit(cache=True)
def _playback(
    plant: tuple[np.ndarray, ...],
    mode: np.ndarray,
    vref: np.ndarray,
    cref: np.ndarray,
    sensors: np.ndarray,
    commands: np.ndarray,
    out: np.ndarray,
) -> None:
    """:func:`drive_replay`'s ticks in one compiled call (``SimPlant.kernel_arrays``): read, keep
    the motor velocity and current, command, advance, exactly as the plant's methods do them
    tick by tick (a Python loop of three calls per tick cost two thirds of identify's drive fit)."""
    p, x, queue, starts, peaks, bends, keys, hist, rec = plant
    for k in range(out.shape[2]):
        PK.read_sensors(p, x, starts, peaks, keys, hist, sensors, rec)
        out[:, 0, k] = sensors[:, S_MOTOR_VELOCITY]
        out[:, 1, k] = sensors[:, S_MOTOR_CURRENT]
        commands[:, C_MODE] = mode[k]
        commands[:, C_VELOCITY_REF] = vref[k]
        commands[:, C_CURRENT_REF] = cref[k]
        PK.push_command(x, queue, commands)
        PK.advance(p, x, queue, starts, peaks, bends, keys, hist, rec)


#: held around the drive's fit: how far each, at the ends of its range, moves the drive's
#: estimates is added to their intervals
DRIVE_NUISANCE: dict[str, tuple[float, float]] = {
    k: HELD[k][1] for k in ("current_bandwidth_hz", "viscous_nm_s_per_rad")
}


#: each side of the round trip is kept within design/plant.md's 1-2 ms ([E]): whole ticks of
#: delay moved from one side to the other leave the drive's response to the recorded commands as
#: it was (the fractions of a tick stay the same), so only the wearer's load, which crosses the
#: sensor side alone, tells them apart, and weakly. Outside a 2-4 ms round trip (no split with
#: both sides in range) the command side's share is kept within _SHARE_BOUNDS instead.
_SIDE_DELAY_S = (0.001, 0.002)
_SHARE_BOUNDS = (0.2, 0.8)
#: the grid of the share: one batch of candidates this far apart in delay, and at most this many
#: rounds of least squares and grid
_SHARE_GRID_S = 1e-4
_ROUNDS = 3
#: bootstrap resamples of the cycles for the share's interval
_BOOTSTRAP = 400


def share_bounds(round_trip_s: float) -> tuple[float, float]:
    """The command side's share of ``round_trip_s`` with each side in ``_SIDE_DELAY_S``."""
    lo = max(_SIDE_DELAY_S[0], round_trip_s - _SIDE_DELAY_S[1]) / round_trip_s
    hi = min(_SIDE_DELAY_S[1], round_trip_s - _SIDE_DELAY_S[0]) / round_trip_s
    return (lo, hi) if hi - lo > 1e-3 else _SHARE_BOUNDS


@dataclass
class DriveFit:
    """:func:`refine_drive`'s estimates, each with its 95 % interval."""

    delay_s: float
    bandwidth_hz: float
    command_share: float
    delay_ci: tuple[float, float]
    bandwidth_ci: tuple[float, float]
    share_ci: tuple[float, float]
    evaluations: int


def refine_drive(
    recs: Sequence[Recording],
    cycles: Sequence[Sequence[int]],
    around: Mapping[str, float],
    *,
    max_nfev: int = 8,
    rounds: int = _ROUNDS,
    nuisance: Mapping[str, tuple[float, float]] | None = None,
) -> DriveFit:
    """The velocity loop's bandwidth, the round-trip delay and its command side's share, from
    batched drive replays (:func:`drive_replay`) of the training cycles (``cycles[i]`` of each
    closed-loop file ``recs[i]``; the drive is the device's, so every file's residuals join one
    fit, and a (file, cycle) pair is a cluster of the intervals), the rest of the plant
    held at ``around`` (named estimates, as :func:`params_of` takes them; its round trip,
    bandwidth and share, 0.5 if absent, are the start). The residuals are the high-passed motor
    velocity and motor current (what the drive's loops shape; the slow part is the motion's),
    each over its own spread. The round trip and the bandwidth come from least squares on the
    velocity, the share from a grid on both signals, in turn (at most ``rounds``): the current
    comes back through the sensor side alone, and where in a tick a command lands shows in it.
    Intervals: the round trip's and bandwidth's cluster-robust over the cycles, widened by what
    each ``nuisance`` (a named estimate held at its nominal value, with the ends of its range)
    would move them to, to first order (one batch: each end's residual at the solution through
    the fit's pseudo-inverse); the share's a bootstrap over the cycles of the grid's minimum."""
    from scipy.optimize import least_squares
    from scipy.signal import butter, sosfiltfilt

    ends: list[int] = []
    masks: list[np.ndarray] = []
    cl_parts: list[np.ndarray] = []
    soses = [butter(2, 2.0 * 2.0 / rec.rate_hz, btype="highpass", output="sos") for rec in recs]
    per_file: list[list[np.ndarray]] = []  # each file's recorded (velocity, current), high-passed
    for f, (rec, cs, sos) in enumerate(zip(recs, cycles, soses, strict=True)):
        cyc = np.asarray(rec.signals["cycle"])
        end = int(np.flatnonzero(cyc == max(cs))[-1]) + 1
        mask = cycle_mask(cyc, cs)[:end]
        ends.append(end)
        masks.append(mask)
        cl_parts.append(cyc[:end][mask] + f * 1_000_000)  # (file, cycle) as one cluster id
        per_file.append(
            [
                sosfiltfilt(sos, np.asarray(rec.signals[name][:end], dtype=np.float64))[mask]
                for name in ("motor_velocity", "motor_current")
            ]
        )
    # the residual's layout: every file's velocity, then every file's current
    recorded = [np.concatenate([pf[i] for pf in per_file]) for i in range(2)]
    scales = [float(np.std(r)) or 1.0 for r in recorded]
    cache: dict[bytes, np.ndarray] = {}
    evals = [0]
    step = 0.02
    n_vel = int(recorded[0].size)

    def cand(x: np.ndarray, share: float, **held: float) -> SimParams:
        """The plant around the drive at ``x`` (log round trip, log bandwidth) and ``share``, with
        ``held`` named estimates set (the nuisances)."""
        return params_of(
            {
                **around,
                "round_trip_delay_s": math.exp(x[0]),
                "velocity_bandwidth_hz": math.exp(x[1]),
                "command_share": share,
                **held,
            }
        )

    def replays(params: list[SimParams]) -> list[np.ndarray]:
        """Each candidate's residual (every file's velocity, then every file's current) against
        the recordings, high-passed and scaled: one batch per file."""
        ws = [drive_replay(rec, params, end) for rec, end in zip(recs, ends, strict=True)]
        out = []
        for j in range(len(params)):
            parts = [
                [np.asarray(sosfiltfilt(so, w[j, i]))[m] for w, m, so in zip(ws, masks, soses, strict=True)]
                for i in range(2)
            ]
            out.append(np.concatenate([(np.concatenate(parts[i]) - recorded[i]) / scales[i] for i in range(2)]))
        return out

    def run_pairs(pairs: list[tuple[np.ndarray, float]]) -> list[np.ndarray]:
        """Residuals (velocity, then current) at each (``x``, share), the new ones in one batch."""
        key = [np.append(x, sh).tobytes() for x, sh in pairs]
        todo = [(k, x, sh) for k, (x, sh) in zip(key, pairs, strict=True) if k not in cache]
        if todo:
            evals[0] += 1
            for (k, _, _), r_ in zip(todo, replays([cand(x, sh) for _, x, sh in todo]), strict=True):
                cache[k] = r_
        return [cache[k] for k in key]

    def run(xs: list[np.ndarray], share: float) -> list[np.ndarray]:
        """Residuals at each ``x`` with the share ``share``."""
        return run_pairs([(x, share) for x in xs])

    def points(x: np.ndarray) -> list[np.ndarray]:
        return [x, x + np.array([step, 0.0]), x + np.array([0.0, step])]

    def jac_at(x: np.ndarray, share: float) -> np.ndarray:
        p = [v[:n_vel] for v in run(points(x), share)]
        return np.column_stack([(p[1] - p[0]) / step, (p[2] - p[0]) / step])

    rt0 = max(around["round_trip_delay_s"], 1e-4)
    s_lo, s_hi = share_bounds(rt0)
    n_grid = max(int(round((s_hi - s_lo) * rt0 / _SHARE_GRID_S)), 2) + 1
    shares = np.linspace(s_lo, s_hi, n_grid)
    x = np.array([math.log(rt0), math.log(around["velocity_bandwidth_hz"])])
    lo, hi = x - math.log(2.0), x + math.log(2.0)
    # the round trip and the bandwidth by least squares on the velocity (smooth in both), the
    # share by a grid on velocity and current together (one batch), in turn. The current's fit
    # against the share is rough, sharpest at the fractions of a tick the recording has, so
    # finite differences across it are no guide; and its broad minimum moves with the bandwidth
    share = float(shares[int(np.argmin(np.abs(shares - around.get("command_share", 0.5))))])
    grid_res: list[np.ndarray] = []
    for _ in range(rounds):
        # the residual at x alone, its two perturbed points when the Jacobian is asked for there
        # (least squares asks at an accepted step only: run with x, they were lost at every
        # rejected one, 20 of identify's 48 drive evaluations)
        r = least_squares(
            lambda x_, sh=share: run([x_], sh)[0][:n_vel],
            x,
            jac=lambda x_, sh=share: jac_at(x_, sh),
            bounds=(lo, hi),
            max_nfev=max_nfev,
        )
        x = r.x
        grid_res = run_pairs([(x, float(sh)) for sh in shares])  # one batch: every share at x
        best = float(shares[int(np.argmin([float(np.sum(v**2)) for v in grid_res]))])
        if best == share:
            break
        share = best
    # intervals: the round trip's and bandwidth's cluster-robust over the cycles (the velocity
    # fit's), the share's from a bootstrap over the cycles of the grid's minimum
    J = jac_at(x, share)
    res = run([x], share)[0][:n_vel]
    cl = np.concatenate(cl_parts)
    ids = np.unique(cl)
    jtj_inv, cov, _ = _cluster_robust(J, res, cl)
    var = np.maximum(np.diag(cov), 0.0)
    both = np.tile(cl, 2)
    per_cycle = np.array([[float(np.sum(v[both == c] ** 2)) for c in ids] for v in grid_res])  # share x cycle
    rng = np.random.default_rng(0)
    picks = rng.integers(0, ids.size, size=(_BOOTSTRAP, ids.size))
    boot = shares[np.argmin(np.stack([per_cycle[:, pk].sum(axis=1) for pk in picks]), axis=1)]
    s_step = float(shares[1] - shares[0])
    share_ci = (
        min(float(np.percentile(boot, 2.5)), share) - s_step,
        max(float(np.percentile(boot, 97.5)), share) + s_step,
    )
    if nuisance:
        held = [(k, v) for k, pair in nuisance.items() for v in pair]
        moved = replays([cand(x, share, **{k: v}) for k, v in held])
        evals[0] += 1
        shifts = [-(jtj_inv @ J.T) @ (m_[:n_vel] - res) for m_ in moved]
        for i in range(0, len(shifts), 2):  # the two ends of one nuisance: +-2 SD apart
            var = var + ((shifts[i + 1] - shifts[i]) / 4.0) ** 2
    half = _t95(int(ids.size)) * np.sqrt(var)
    return DriveFit(
        delay_s=math.exp(x[0]),
        bandwidth_hz=math.exp(x[1]),
        command_share=share,
        delay_ci=(math.exp(x[0] - half[0]), math.exp(x[0] + half[0])),
        bandwidth_ci=(math.exp(x[1] - half[1]), math.exp(x[1] + half[1])),
        share_ci=share_ci,
        evaluations=evals[0],
    )
