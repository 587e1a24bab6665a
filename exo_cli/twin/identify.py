"""Identify the plant from recorded trials alone (``design/digital-twin.md``).

Uses only ``/signals``, ``/tare``, the protocol and the controller settings (never ``/truth``,
never the plant values of ``config_json``). Two stages, both on the training cycles (the last
30 % of each file's complete cycles are held out):

1. direct regressions on what the signals show nearly directly, each repeated per cycle so that
   the spread over cycles gives the 95 % interval (t interval over the cycles):
   the load-cell filter and noise from the force's spectrum (in-trial above 200 Hz, where it is
   the noise, with the upright tare, where the filter's corner shows); the drive's velocity loop and the
   round-trip delay from velocity_ref -> motor_velocity (a delayed first-order lag); the
   transmission in each direction from current against force split by the sign of the motor
   velocity (capstan friction and gear losses act together: only the two branch slopes are
   told, the split assumes the driving efficiency nominal); and the series stiffness, the cable
   paid out per radian and the zero-stretch offset from motor position against force and trunk
   angle (pulley cable = offset + interface compression(F) + F / k_b - pay-out x theta). The
   drive (the round trip, its split between the command and the sensor side, the velocity
   loop) is then fitted on batched replays of the recorded commands (:func:`refine_drive`),
   around the regressions' plant and again around the refined one;
2. a simulation-based refinement (``scipy.optimize.least_squares``) of the parameters the
   replay is most sensitive to, every Jacobian evaluated as one batch of the simulated plant
   replaying the recorded motion (:func:`exo_cli.twin.replay.simulate`); its interval is the
   cluster-robust (cycles as clusters) covariance of the fit, with how far the values held
   nominal (``HELD``), each at either end of its range, move the fit.

Every fit lets the simulated wearer follow the gyro-anchored trunk angle (:mod:`exo_cli.twin.motion`:
the IMU's fused angle has a slow dynamic error in the stoop's own band, which biased the fits);
the held-out cycles are then replayed on the twin and on the nominal plant with the same motion,
as every replay is (``design/digital-twin.md``, "Replay"), and the fit % of both is reported
("Fit").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from exo_cli.errors import TrialFileError
from exo_cli.plant.sim.params import SimParams, plant_spread
from exo_cli.twin import motion, screen
from exo_cli.twin.plantfile import Estimate, Fit, Lumped, PlantFile, Source, nest
from exo_cli.twin.replay import (
    Recording,
    _zero_phase_lowpass,
    cycle_mask,
    fits,
    load_recording,
    mean_plant,
    simulate,
)

MIN_CYCLES = 3  #: complete cycles a file needs: at least 2 to fit on, 1 to hold out
HOLD_OUT_FRACTION = 0.3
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


def branch_told(pooled: Sequence[float], per_cycle: Sequence[float]) -> bool:
    """Whether a branch's regression of current against force tells its transmission: a positive
    slope in every file and in at least 3 cycles, their spread within half the mean (a closed-loop
    stoop's spread is 2-5 %; an open-loop one's paying-out branch, with a few hundred samples of
    steady motion, gives slopes of either sign)."""
    v = np.asarray([x for x in per_cycle if math.isfinite(x)])
    if not pooled or not all(math.isfinite(x) and x > 0.0 for x in pooled) or v.size < 3 or np.any(v <= 0.0):
        return False
    return float(np.std(v, ddof=1)) <= 0.5 * float(np.mean(v))


@dataclass
class Split:
    train: list[int]
    hold: list[int]


def split_cycles(rec: Recording) -> Split:
    """The training and held-out cycles of a file: the last 30 % of its complete cycles (at
    least one) are held out. Refuses, in one sentence, a trial too short to identify."""
    complete = rec.complete_cycles()
    # the first cycle carries the force ramp-in: it is a cycle like the others for the fit
    if len(complete) < MIN_CYCLES:
        if rec.status != "complete":
            raise TrialFileError(
                f"{rec.path}: the trial was aborted ({rec.abort_reason or 'safety stop'}) after "
                f"{len(complete)} complete cycle(s); at least {MIN_CYCLES} are needed to identify "
                "(fit on some, check on the rest): record a longer trial, or add this one to others "
                "of the same subject.",
                exit_code=2,
            )
        raise TrialFileError(
            f"{rec.path}: {len(complete)} complete cycle(s), too short to identify (at least "
            f"{MIN_CYCLES}: fit on some, check on the rest); record at least {MIN_CYCLES} cycles "
            "(`exo run-trial --cycles 10`).",
            exit_code=2,
        )
    n_hold = max(1, int(round(HOLD_OUT_FRACTION * len(complete))))
    return Split(train=complete[:-n_hold], hold=complete[-n_hold:])


# --- stage 1: direct regressions -----------------------------------------------------------------
@dataclass
class Direct:
    values: dict[str, float] = field(default_factory=dict)
    ci: dict[str, tuple[float, float]] = field(default_factory=dict)
    methods: dict[str, str] = field(default_factory=dict)


#: the load cell's ADC step, assumed nominal (full scale and resolution are not told by a
#: recording): its white quantisation noise is part of what the force's spectrum shows
_LC_LSB_N = 2.0 * NOMINAL.load_cell.full_scale_n / 2.0**NOMINAL.load_cell.resolution_bits
_NOISE_BAND = (0.2, 0.495)  #: in-trial band of the noise fit (cycles per sample: 200-495 Hz at 1 kHz)


def _lc_psd(
    log_noise: float, log_hz: float, b: float, w: np.ndarray, rate: float, step_n: float = _LC_LSB_N
) -> np.ndarray:
    """One-sided spectrum (per cycle per sample) of the recorded force's noise: white noise
    (RMS exp(log_noise)) through the drive's first-order low-pass (``kernel``: x += alpha (raw - x),
    alpha = 1 - exp(-2 pi f_c / rate)), the quantisation step's white noise (``step_n``: the
    simulated plant's ADC, a rig's DBC step), then the return transport's
    interpolation of two ticks y = (1 - f) x[k] + f x[k-1], whose power gain is
    1 - 2B + 2B cos w with B = f (1 - f)."""
    alpha = 1.0 - math.exp(-2.0 * math.pi * math.exp(log_hz) / rate)
    h2 = alpha**2 / (1.0 - 2.0 * (1.0 - alpha) * np.cos(w) + (1.0 - alpha) ** 2)
    i2 = 1.0 - 2.0 * b + 2.0 * b * np.cos(w)
    return np.asarray(2.0 * (math.exp(2.0 * log_noise) * h2 + step_n**2 / 12.0) * i2)


#: a rig's force reading is held over when more than this share of the training ticks repeat the
#: previous tick's whole drive reading (force, motor position and velocity, all bit for bit)
_HELD_MAX = 0.01


@dataclass(frozen=True)
class ForcePath:
    """How the recorded force reached the file, as far as the file tells (``attrs["plant"]``,
    the packaged DBC): the transport's interpolation (None: fitted), the quantisation step and
    whether the in-trial spectrum is the load cell's noise."""

    interpolation_b: float | None
    step_n: float
    in_trial: bool
    note: str = ""


def held_fraction(rec: Recording, cycles: Sequence[int]) -> float:
    """Share of the ticks of ``cycles`` whose drive reading (force, motor position and velocity)
    repeats the previous tick's exactly: a drive sampled on its own clock and fetched once per
    host tick is read twice when the clocks slip (and a sample is skipped when they slip back)."""
    s = rec.signals
    mask = cycle_mask(np.asarray(s["cycle"]), cycles)[1:]
    if not mask.any():
        return 0.0
    same = np.ones(mask.size, dtype=bool)
    for name in ("force", "motor_position", "motor_velocity"):
        if name not in s:
            return 0.0
        same &= np.diff(np.asarray(s[name], dtype=np.float64)) == 0.0
    return float(np.mean(same[mask]))


#: a rig's force is the DBC's frames as sent when at least this share of its samples (training
#: cycles and tare) lies on the DBC's step; a real link's decoded values all do
_ON_GRID_MIN = 0.99


def on_step_grid(rec: Recording, cycles: Sequence[int], step: float) -> float:
    """Share of the force samples (the upright tare and ``cycles``) that are whole multiples of
    ``step`` (to 1e-6 of a step): a value decoded from a CAN frame is raw x scale, one that passed
    through an interpolation or a filter after the link is not."""
    s = rec.signals
    f = np.asarray(s["force"], dtype=np.float64)
    mask = cycle_mask(np.asarray(s["cycle"]), cycles)
    mask[: rec.tare_ticks] = True
    x = f[mask & np.isfinite(f)] / step
    if not x.size:
        return 0.0
    return float(np.mean(np.abs(x - np.round(x)) <= 1e-6 * np.maximum(1.0, np.abs(x)) + 1e-6))


def force_path(rec: Recording, cycles: Sequence[int]) -> ForcePath:
    """The force's path from the file: the simulated plant's transport interpolates two ticks
    (B fitted) after its ADC step (nominal); a rig's real link delivers the drive's samples as
    they are (B = 0) at the DBC's ``cable_force`` step (rig-interface.md; the drive's own ADC
    step is not told and, below it, not seen), and when the drive's readings are held over
    (``held_fraction``) the in-trial force above 200 Hz is the force's motion sampled at the
    wrong ticks, not the load cell's noise: then the upright tare alone tells the load cell."""
    if str(rec.attrs.get("plant", "sim")) != "rig":
        return ForcePath(None, _LC_LSB_N, True)
    from exo_cli.rig.dbc import load_database

    step = float(load_database().sensors.get_signal_by_name("cable_force").scale)
    on_grid = on_step_grid(rec, cycles, step)
    if on_grid < _ON_GRID_MIN:
        # the file says "rig" but its force is not the DBC's frames as sent: something between
        # the link and the file (a resampling, an interpolating transport, another tool's export)
        # shaped its spectrum, so the transport is not assumed away: it is fitted, as on a
        # simulated file. (Assuming B = 0 here made Whittle's fit explain the interpolation's
        # roll-off towards 500 Hz with the filter: 2.7 Hz [0.7, 10] for a 30 Hz filter.)
        note = (
            f"a rig recording whose force is not on the DBC's {step:g} N step ({100.0 * on_grid:.0f} % of the "
            "samples on it): not the link's frames as sent, so the transport's interpolation is fitted and the "
            "quantisation step taken nominal"
        )
        return ForcePath(None, _LC_LSB_N, True, note)
    held = held_fraction(rec, cycles)
    if held > _HELD_MAX:
        note = (
            f"Whittle fit of the upright tare's periodogram alone: a rig recording whose drive readings are held "
            f"over on {100.0 * held:.1f} % of the in-trial ticks (the drive's clock slips against the host's), so "
            "its in-trial force above 200 Hz is the force's motion read at slipping ticks, not the load cell's "
            f"noise (real link: no interpolation; DBC step {step:g} N); interval from Whittle's Fisher information"
        )
        return ForcePath(0.0, step, False, note)
    return ForcePath(0.0, step, True, f"rig recording: real link, no interpolation; DBC step {step:g} N")


def load_cell_noise(rec: Recording, cycles: Sequence[int]) -> tuple[float, float, float, float, float, float]:
    """Load-cell low-pass (Hz) and noise (N RMS before the filter) from the force's spectrum.

    Above 200 Hz the in-trial force is its noise (the loop and the motion live below: from 100 Hz
    the loop's share biased the noise low by up to 20 % on simulated recordings): Welch's spectrum of the
    training cycles (tens of thousands of samples) tells the transport's interpolation B and
    the noise level seen through the filter's skirt (noise x alpha) precisely, but not the two
    apart. The filter's corner shows in the upright tare's periodogram (drive disabled, cable
    slack: the reading is the filtered noise, all of it). Both are fitted together by Whittle's
    likelihood. Interval: from Whittle's Fisher information (log scale; the tare's few hundred
    samples are most of the uncertainty). The model follows the force's path (``force_path``): on
    a rig, no interpolation, the DBC's step, and the tare alone when the drive's readings are held
    over. Returns (lowpass, lo, hi, noise, lo, hi)."""
    from scipy.optimize import least_squares, minimize
    from scipy.signal import periodogram, welch

    nan6 = (float("nan"),) * 6
    f = np.asarray(rec.signals["force"], dtype=np.float64)
    rate = rec.rate_hz
    cyc = np.asarray(rec.signals["cycle"])
    tare = f[10 : rec.tare_ticks]
    if tare.size < 100 or float(np.std(tare)) == 0.0:
        return nan6
    path = force_path(rec, cycles)
    step = path.step_n
    x0 = np.array([math.log(NOMINAL.load_cell.noise_rms_n), math.log(NOMINAL.load_cell.lowpass_hz)])
    w_t, p_t, k_w = np.zeros(0), np.zeros(0), 0.0
    if path.in_trial:
        pw, n_w = None, 0
        fr = np.zeros(0)
        for c in cycles:
            seg = f[cyc == c]
            if seg.size < 512:
                continue
            fr, p_ = welch(seg, fs=1.0, nperseg=256, detrend="linear")
            pw = p_ * seg.size if pw is None else pw + p_ * seg.size
            n_w += seg.size
        if pw is None:
            return nan6
        pw = pw / n_w
        k_w = n_w / 128.0  # Welch segments averaged (256 long, half overlapping)
        band = (fr >= _NOISE_BAND[0]) & (fr <= _NOISE_BAND[1])
        w_t, p_t = 2.0 * math.pi * fr[band], pw[band]
    if path.interpolation_b is None:
        r3 = least_squares(
            lambda x: np.log(_lc_psd(x[0], x[1], x[2], w_t, rate, step)) - np.log(p_t),
            x0=np.append(x0, 0.1),
            bounds=([math.log(1e-3), math.log(2.0), 0.0], [math.log(10.0), math.log(0.45 * rate), 0.25]),
        )
        b, start = float(r3.x[2]), np.asarray(r3.x[:2])
    else:
        b, start = path.interpolation_b, x0

    fz, iz = periodogram(tare, fs=1.0, detrend="constant")
    sel = (fz > 0) & (fz < 0.5)
    w_z, i_z = 2.0 * math.pi * fz[sel], iz[sel]

    def nll(x: np.ndarray) -> float:
        s_z = _lc_psd(x[0], x[1], b, w_z, rate, step)
        tare_part = float(np.sum(np.log(s_z) + i_z / s_z))
        if not w_t.size:
            return tare_part
        s_t = _lc_psd(x[0], x[1], b, w_t, rate, step)
        return float(k_w * np.sum(np.log(s_t) + p_t / s_t)) + tare_part

    x = np.asarray(minimize(nll, start, method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-6}).x)
    noise, hz = math.exp(x[0]), math.exp(x[1])
    # Whittle's Fisher information (each averaged bin counts as many periodogram ordinates as
    # segments went into it), by finite differences of log S
    groups = [(w_z, 1.0)] + ([(w_t, k_w)] if w_t.size else [])
    info = np.zeros((2, 2))
    h = 1e-5
    for w_, weight in groups:
        g = np.column_stack(
            [
                (
                    np.log(_lc_psd(x[0] + h * (j == 0), x[1] + h * (j == 1), b, w_, rate, step))
                    - np.log(_lc_psd(x[0] - h * (j == 0), x[1] - h * (j == 1), b, w_, rate, step))
                )
                / (2.0 * h)
                for j in range(2)
            ]
        )
        info += weight * g.T @ g
    half = 1.96 * np.sqrt(np.maximum(np.diag(np.linalg.pinv(info)), 0.0))
    return (
        hz,
        math.exp(x[1] - half[1]),
        math.exp(x[1] + half[1]),
        noise,
        math.exp(x[0] - half[0]),
        math.exp(x[0] + half[0]),
    )


def velocity_loop(rec: Recording, cycles: Sequence[int]) -> tuple[float, float, list[float], list[float]]:
    """Round-trip delay (s) and velocity-loop bandwidth (Hz) from velocity_ref -> motor_velocity:
    the drive's PI on the rotor inertia, then the delay, fitted by least squares; also per cycle.
    (A regression of the current on the delayed velocity error, the drive's own law, was tried:
    the transport's interpolation of the measured signals biases its gains by up to 15 % on
    simulated recordings, this one by up to 10 % and gives the better replays.)"""
    from scipy.optimize import least_squares
    from scipy.signal import cont2discrete, lfilter

    s = rec.signals
    vref = np.asarray(s["velocity_ref"], dtype=np.float64)
    w = np.asarray(s["motor_velocity"], dtype=np.float64)
    rate = rec.rate_hz
    k = np.arange(vref.size, dtype=np.float64)

    ratio_i = NOMINAL.drive.velocity_integral_ratio
    tau_i = rate / (2.0 * math.pi * NOMINAL.drive.current_bandwidth_hz)  # ticks

    def model(x: np.ndarray) -> np.ndarray:
        # the drive's PI on the rotor inertia (``plant.pack_params``: kp = J w_v / K_t, zero at
        # ratio x w_v): w / w_ref = (w_v s + r w_v^2) / (s^2 + w_v s + r w_v^2), then the delay
        delay_ticks, tau_ticks = x
        wv = 1.0 / max(tau_ticks, 1e-3)  # rad per tick
        # with the current loop's first-order lag tau_i (nominal): L = w_v (s + r w_v) / (s^2 (1 + tau_i s))
        den_c = [tau_i, 1.0, wv, ratio_i * wv * wv]
        num, den, _ = cont2discrete(([wv, ratio_i * wv * wv], den_c), 1.0, method="zoh")
        y = lfilter(np.ravel(num), den, vref)
        return np.asarray(np.interp(k - delay_ticks, k, y), dtype=np.float64)

    def fit(mask: np.ndarray) -> tuple[float, float]:
        r = least_squares(
            lambda x: (model(x) - w)[mask], x0=[3.0, 1.6], bounds=([0.0, 0.05], [20.0, 20.0]), x_scale=[1.0, 1.0]
        )
        return float(r.x[0]) / rate, rate / (2.0 * math.pi * float(r.x[1]))

    cyc = np.asarray(s["cycle"])
    d, bw = fit(cycle_mask(cyc, cycles))
    per_d, per_bw = [], []
    for c in cycles:
        dc, bc = fit(cycle_mask(cyc, [c]))
        per_d.append(dc)
        per_bw.append(bc)
    return d, bw, per_d, per_bw


def drive_replay(rec: Recording, params: Sequence[SimParams], n_ticks: int) -> np.ndarray:
    """The recorded commands (mode, velocity and current references) sent to a batch of simulated
    drives, the recorded motion driving the wearer: the motor velocity and current each would
    measure (batch x 2 x ticks: velocity, current), each plant's mean (:func:`mean_plant`: a
    drawn current noise would pull the fit towards the delay whose interpolation smooths it
    most). The controller is left out, so their fast part is the drive's response to the
    recorded reference, sample for sample, and not the loop's noise."""
    from exo_cli.plant.base import (
        C_CURRENT_REF,
        C_MODE,
        C_VELOCITY_REF,
        S_MOTOR_CURRENT,
        S_MOTOR_VELOCITY,
        new_commands,
        new_sensors,
    )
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


#: named estimates held at nominal around the fits but not known: (nominal, design/plant.md's
#: range), the range taken as +-2 SD
HELD: dict[str, tuple[float, tuple[float, float]]] = {
    "imu_latency_s": (NOMINAL.imu.latency_s, plant_spread("imu.latency_s")),  # 5-15 ms
    "viscous_nm_s_per_rad": (NOMINAL.motor.viscous_nm_s_per_rad, plant_spread("motor.viscous_nm_s_per_rad")),
    "current_bandwidth_hz": (NOMINAL.drive.current_bandwidth_hz, plant_spread("drive.current_bandwidth_hz")),
}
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
        r = least_squares(
            lambda x_, sh=share: run(points(x_), sh)[0][:n_vel],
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


def _since_reversal(q: np.ndarray) -> np.ndarray:
    """Motor travel (rad) since its last reversal, sample by sample."""
    out = np.zeros_like(q)
    dq = np.diff(q, prepend=q[0])
    sign = 0.0
    acc = 0.0
    for i in range(q.size):
        s_i = math.copysign(1.0, dq[i]) if dq[i] != 0.0 else sign
        if s_i != sign:
            acc = 0.0
            sign = s_i
        acc += abs(dq[i])
        out[i] = acc
    return out


def transmission(
    rec: Recording, cycles: Sequence[int], lowpass_hz: float
) -> tuple[dict[str, float], dict[str, list[float]]]:
    """Current against force, per direction of motion: K_t i - J dw/dt = a F + c + b w on the
    samples where the motor turns steadily one way (well past its last reversal, so that the
    sheath friction state has settled). The slopes are the branch transmissions (motor torque
    per N at the exo end); the intercepts the Coulomb friction."""
    s = rec.signals
    tr = rec.protocol.body.controller.transmission
    kt, ratio = tr.torque_constant_nm_per_a, tr.pulley_radius_m / tr.gear_ratio
    rate = rec.rate_hz
    f = np.asarray(s["force"], dtype=np.float64)
    i = np.asarray(s["motor_current"], dtype=np.float64)
    w = np.asarray(s["motor_velocity"], dtype=np.float64)
    q = np.asarray(s["motor_position"], dtype=np.float64)

    def lp(x: np.ndarray) -> np.ndarray:
        return _zero_phase_lowpass(x, 20.0 / rate)

    f_s, i_s, w_s = lp(f), lp(i), lp(w)
    tau = 1.0 / (2.0 * math.pi * lowpass_hz) if lowpass_hz > 0 else 0.0
    f_true = f_s + tau * np.gradient(f_s) * rate  # undo the load cell's first-order filter
    wdot = np.gradient(w_s) * rate
    y = kt * i_s - NOMINAL.motor.inertia_kg_m2 * wdot
    travel = _since_reversal(lp(q)) * ratio  # cable metres since the last reversal
    settled = travel > 3.0 * NOMINAL.cable.slip_distance_m
    cyc = np.asarray(s["cycle"])

    def fit(mask: np.ndarray) -> tuple[float, float]:
        if mask.sum() < 50:
            return float("nan"), float("nan")
        X = np.column_stack([f_true[mask], np.ones(mask.sum()), w_s[mask]])
        coef, *_ = np.linalg.lstsq(X, y[mask], rcond=None)
        return float(coef[0]) / ratio, float(coef[1])

    out: dict[str, float] = {}
    per: dict[str, list[float]] = {"s_in": [], "s_out": [], "coulomb": []}
    for which, sel in (("in", w_s > 3.0), ("out", w_s < -3.0)):
        base = sel & settled & (f_true > 10.0)
        slope, icpt = fit(base & cycle_mask(cyc, cycles))
        out[f"s_{which}"] = slope
        out[f"c_{which}"] = icpt
        for c in cycles:
            per[f"s_{which}"].append(fit(base & cycle_mask(cyc, [c]))[0])
    out["coulomb"] = 0.5 * (out["c_in"] - out["c_out"])
    return out, per


def stiffness(
    rec: Recording, cycles: Sequence[int], lowpass_hz: float, imu_latency_s: float, mu_theta: float
) -> tuple[dict[str, float], dict[str, list[float]]]:
    """Series stiffness, pay-out and zero-stretch offset from the chain's geometry:
    x_pulley + P theta = c0 + ln(1 + A F / B) / A + F / k_b on the taut samples (x_pulley the cable
    at the pulley from motor_position, theta the true trunk angle as the replay takes it,
    F the load-cell force with its filter undone): the interface spring of ``kernel.interface_force``
    inverted (B = k_low x scale, A = stiffening x scale), the cable in series."""
    from scipy.optimize import least_squares

    s = rec.signals
    tr = rec.protocol.body.controller.transmission
    ratio = tr.pulley_radius_m / tr.gear_ratio
    rate = rec.rate_hz
    f = _zero_phase_lowpass(np.asarray(s["force"], dtype=np.float64), 20.0 / rate)
    tau = 1.0 / (2.0 * math.pi * lowpass_hz) if lowpass_hz > 0 else 0.0
    f_true = f + tau * np.gradient(f) * rate
    xp = np.asarray(s["motor_position"], dtype=np.float64) * ratio
    from exo_cli.plant.sim import kernel as K
    from exo_cli.twin.replay import motion_table

    theta = motion_table(rec, imu_latency_s)[:-1, K.R_TRUE]
    cyc = np.asarray(s["cycle"])
    # T ~ F: the sheath's friction factor on the mean tension (exp(+-mu Theta / 2)) is left to
    # the simulation (taking it as the motor's direction biased the offset on these recordings)
    del mu_theta
    tension = f_true
    taut = f_true > 8.0

    kb = NOMINAL.cable.stiffness_n_per_m

    def model(x: np.ndarray, m: np.ndarray) -> np.ndarray:
        p, c0, la, lb = x
        a, b = math.exp(la), math.exp(lb)
        ff = f_true[m]
        return np.asarray(c0 + np.log1p(a * ff / b) / a + tension[m] / kb - p * theta[m] - xp[m], dtype=np.float64)

    x0 = np.array(
        [
            NOMINAL.interface.cable_per_bend_m_per_rad * NOMINAL.interface.bending_ratio,
            0.0,
            math.log(NOMINAL.interface.stiffening_per_m),
            math.log(NOMINAL.interface.stiffness_low_n_per_m),
        ]
    )
    lo = np.array([0.001, -0.2, math.log(1.0), math.log(200.0)])
    hi = np.array([0.1, 0.2, math.log(1000.0), math.log(50000.0)])

    def fit(m: np.ndarray) -> np.ndarray:
        if m.sum() < 200:
            return np.full(4, np.nan)
        mm = np.flatnonzero(m)[::5]
        sel = np.zeros_like(m)
        sel[mm] = True
        r = least_squares(lambda x: model(x, sel), x0=x0, bounds=(lo, hi), x_scale=[0.01, 1e-3, 0.3, 0.3])
        return np.asarray(r.x)

    def named(x: np.ndarray) -> dict[str, float]:
        return {
            "payout_m_per_rad": float(x[0]),
            "c0_m": float(x[1]),
            "stiffening_scaled_per_m": math.exp(x[2]),
            "k_low_scaled_n_per_m": math.exp(x[3]),
            **{
                f"series_stiffness_{int(f_)}n": series_stiffness(math.exp(x[3]), math.exp(x[2]), kb, f_)
                for f_ in SERIES_AT_N
            },
        }

    pooled = named(fit(taut & cycle_mask(cyc, cycles)))
    per: dict[str, list[float]] = {k: [] for k in pooled}
    for c in cycles:
        xc = fit(taut & cycle_mask(cyc, [c]))
        if np.all(np.isfinite(xc)):
            for k, v in named(xc).items():
                per[k].append(v)
    # slack when donned: the pulley's first recorded position against the zero-stretch offset
    pooled["slack_m"] = pooled["c0_m"] - float(xp[0])
    per["slack_m"] = [c - float(xp[0]) for c in per["c0_m"]]
    return pooled, per


SERIES_AT_N = (50.0, 150.0)  #: forces at which the series stiffness is reported


def series_stiffness(k_low_scaled: float, stiffening_scaled: float, kb: float, force_n: float) -> float:
    """Tangent stiffness pulley-to-back at ``force_n``: the interface's (k_low + a F) x scale in
    series with the cable's k_b (``kernel.interface_force``, ``cable_tension``)."""
    return 1.0 / (1.0 / (k_low_scaled + stiffening_scaled * force_n) + 1.0 / kb)


# --- the plant table from the estimates ----------------------------------------------------------
def split_transmission(s_in: float, s_out: float) -> tuple[float, float, float]:
    """(mu Theta, eta_driving, eta_backdriven) from the two branch slopes
    s_in = exp(mu Theta) / eta_d and s_out = exp(-mu Theta) eta_b (``design/plant.md``'s capstan
    with the gear losses): only the two are told; the split assumes eta_d nominal, unless that
    would make eta_b exceed 1 (then eta_b = 1)."""
    eta_d = NOMINAL.motor.gear_efficiency_driving
    mu_theta = math.log(max(s_in * eta_d, 1e-6))
    eta_b = s_out * math.exp(mu_theta)
    if eta_b > 1.0:
        eta_b = 1.0
        mu_theta = math.log(max(1.0 / s_out, 1.0))
        eta_d = min(1.0, math.exp(mu_theta) / s_in)
    return max(mu_theta, 0.0), eta_d, min(max(eta_b, 0.05), 1.0)


@dataclass
class Vector:
    """The refined parameters as a vector (log scale) and back to dotted [plant] keys."""

    names: tuple[str, ...]
    to_flat: Callable[[np.ndarray], dict[str, float]]


def plant_flat(d: dict[str, float]) -> dict[str, float]:
    """Dotted [plant] keys from the named estimates (see :func:`identify` for the splits)."""
    bend = NOMINAL.cable.sheath_bend_rad
    mu_theta, eta_d, eta_b = split_transmission(d["s_in"], d["s_out"])
    gamma = NOMINAL.interface.bending_ratio
    bl_half = 0.5 * NOMINAL.motor.backlash_rad * NOMINAL.motor.pulley_radius_m
    kb = d.get("cable_stiffness_n_per_m", NOMINAL.cable.stiffness_n_per_m)
    t0 = kb * (bl_half - d["c0_m"])
    backlash = NOMINAL.motor.backlash_rad
    if t0 < 0.0:  # the offset says more play than nominal: no pretension, the play from the offset
        t0 = 0.0
        backlash = 2.0 * d["c0_m"] / NOMINAL.motor.pulley_radius_m
    flat = {
        "cable.mu": min(mu_theta / bend, 1.0),
        "motor.gear_efficiency_driving": eta_d,
        "motor.gear_efficiency_backdriven": min(eta_b, 1.0 / eta_d),
        "motor.coulomb_nm": max(d.get("coulomb", NOMINAL.motor.coulomb_nm), 0.0),
        "cable.stiffness_n_per_m": kb,
        "cable.pretension_n": t0,
        "motor.backlash_rad": backlash,
        "cable.initial_slack_m": max(d["slack_m"], 0.0),
        "cable.sheath_bend_cycle_variation": 0.0,
        "interface.stiffness_low_n_per_m": d["k_low_scaled_n_per_m"],
        "interface.stiffening_per_m": d["stiffening_scaled_per_m"],
        "interface.stiffness_scale": 1.0,
        "interface.cable_per_bend_m_per_rad": d["payout_m_per_rad"] / gamma,
        "interface.bending_ratio": gamma,
        "drive.velocity_bandwidth_hz": d["velocity_bandwidth_hz"],
        "drive.can_delay_s": d.get("command_share", 0.5) * d["round_trip_delay_s"],
        "drive.sensor_delay_s": (1.0 - d.get("command_share", 0.5)) * d["round_trip_delay_s"],
        "load_cell.lowpass_hz": d["lowpass_hz"],
        "load_cell.noise_rms_n": d["noise_rms_n"],
        "imu.latency_s": d.get("imu_latency_s", NOMINAL.imu.latency_s),
    }
    flat.update({key: d[name] for name, key in _OPTIONAL_KEYS.items() if name in d})
    return flat


#: named estimates that are [plant] keys as they are, present only once estimated (or, for the
#: drive's nuisances, only while they are probed: DRIVE_NUISANCE)
_OPTIONAL_KEYS = {
    "damping_n_s_per_m": "interface.damping_n_s_per_m",
    "slip_m": "cable.slip_distance_m",
    "current_bandwidth_hz": "drive.current_bandwidth_hz",
    "viscous_nm_s_per_rad": "motor.viscous_nm_s_per_rad",
}


def _drive_defaults() -> dict[str, float]:
    """Nominal values of every named estimate (for a drive replay before the rest is known)."""
    n = NOMINAL
    return {
        "s_in": math.exp(n.cable.mu * n.cable.sheath_bend_rad) / n.motor.gear_efficiency_driving,
        "s_out": math.exp(-n.cable.mu * n.cable.sheath_bend_rad) * n.motor.gear_efficiency_backdriven,
        "coulomb": n.motor.coulomb_nm,
        "cable_stiffness_n_per_m": n.cable.stiffness_n_per_m,
        "c0_m": 0.5 * n.motor.backlash_rad * n.motor.pulley_radius_m - n.cable.pretension_n / n.cable.stiffness_n_per_m,
        "slack_m": n.cable.initial_slack_m,
        "k_low_scaled_n_per_m": n.interface.stiffness_low_n_per_m,
        "stiffening_scaled_per_m": n.interface.stiffening_per_m,
        "payout_m_per_rad": n.interface.cable_per_bend_m_per_rad * n.interface.bending_ratio,
        "velocity_bandwidth_hz": n.drive.velocity_bandwidth_hz,
        "round_trip_delay_s": n.drive.can_delay_s + n.drive.sensor_delay_s,
        "lowpass_hz": n.load_cell.lowpass_hz,
        "noise_rms_n": n.load_cell.noise_rms_n,
    }


def params_of(d: dict[str, float]) -> SimParams:
    from exo_cli.twin.replay import params_from_flat

    return params_from_flat(plant_flat(d))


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


def _residual_parts(
    rec: Recording, sim_signals: dict[str, np.ndarray], mask: np.ndarray, scales: dict[str, float]
) -> np.ndarray:
    parts = []
    n = mask.size
    for name in _REF_SIGNALS:
        y = _lp(rec.signals[name], rec.rate_hz)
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
            for rec, end, mask, sc in zip(recs, horizon, masks, scales, strict=True):
                sims = simulate(rec, [mean_plant(c) for c in cands], n_ticks=end)
                per_file.append([_residual_parts(rec, sm.signals, mask, sc) for sm in sims])
                for x, sm in zip(todo, sims, strict=True):
                    if sm.stop_reason:
                        stopped.add(x.tobytes())
            for j, x in enumerate(todo):
                cache[x.tobytes()] = np.concatenate([pf[j] for pf in per_file])
        return [cache[x.tobytes()] for x in xs]

    def jac_points(x: np.ndarray) -> list[np.ndarray]:
        return [x] + [x + step * np.eye(len(x))[i] for i in range(len(x))]

    def columns(x: np.ndarray) -> np.ndarray:
        return difference_columns(run, x, step, lambda p: p.tobytes() in stopped)

    def fun(x: np.ndarray) -> np.ndarray:
        return run(jac_points(x))[0]  # the perturbed points come with it, in the same batch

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


# --- the whole identification --------------------------------------------------------------------
@dataclass
class FileFit:
    """One source file's held-out cycles and their fit % with the twin and the nominal plant."""

    path: str
    hold: list[int]
    twin: dict[str, float]
    nominal: dict[str, float]
    #: where the supervisor stopped each replay ("" when it ran to the end)
    stops: dict[str, str] = field(default_factory=dict)


@dataclass
class Identified:
    plant_file: PlantFile
    per_file_fit: list[FileFit]
    evaluations: int
    lumped_values: dict[str, float]
    #: the estimates not identified (``twin.screen``) and what the plant file keeps instead
    rejected: dict[str, screen.Rejected] = field(default_factory=dict)


def _check_sources(recs: Sequence[Recording]) -> None:
    """One subject's files, each once (a file given twice would count its cycles twice, and
    narrow every interval for nothing)."""
    seen: dict[str, Recording] = {}
    for r in recs:
        if r.sha256 in seen:
            raise TrialFileError(
                f"{r.path}: the same recording as {seen[r.sha256].path} (sha256 {r.sha256[:12]}...); give each "
                "trial once.",
                exit_code=2,
            )
        seen[r.sha256] = r
    ids = {r.subject.id for r in recs}
    if len(ids) > 1:
        raise TrialFileError(
            f"{recs[0].path}: the files are of different subjects ({', '.join(sorted(ids))}); a twin is "
            "one subject's: identify each subject's files separately.",
            exit_code=2,
        )


def identify(
    paths: Sequence[str | Path], *, refine_nfev: int = 6, progress: Callable[[str], None] | None = None
) -> Identified:
    """Identify one subject's plant from its trial files (see the module docstring)."""
    from exo_cli import __version__
    from exo_cli.run.session import now_utc

    say = progress or (lambda _m: None)
    measured = [load_recording(p) for p in paths]
    _check_sources(measured)
    splits = [split_cycles(r) for r in measured]
    # every fit below, and the held-out fit, lets the simulated wearer follow the gyro-anchored
    # angle (twin.motion) where the file has a usable rate, as design/digital-twin.md's replay does
    motions = [motion.of_recording(r) for r in measured]
    recs = [replace(r, wearer_angle_rad=m.angle_rad) if m.used else r for r, m in zip(measured, motions, strict=True)]
    for r, m in zip(measured, motions, strict=True):
        if not m.used:
            say(f"{r.path.name}: the wearer follows the measured angle ({m.reason})")
    closed = [i for i, r in enumerate(recs) if r.protocol.body.controller.mode == "closed-loop"]
    imu_latency = NOMINAL.imu.latency_s
    drive_evals = 0
    est: dict[str, float] = {}
    ci: dict[str, tuple[float, float]] = {}
    method: dict[str, str] = {}

    # velocity loop and delay (closed loop only: open loop sends no velocity reference)
    say("drive: velocity loop and round-trip delay")
    if closed:
        vals = [velocity_loop(recs[i], splits[i].train) for i in closed]
        for j, key in enumerate(("round_trip_delay_s", "velocity_bandwidth_hz")):
            est[key] = float(np.mean([v[j] for v in vals]))
            per_cycle: list[float] = [x for v in vals for x in (v[2] if j == 0 else v[3])]
            lo_, hi_ = _interval(est[key], per_cycle)
            # the resolution of the fit's model (the drive's 20 kHz PI and its transport seen
            # at 1 kHz): on simulated recordings the delay is within a quarter tick, the bandwidth
            # within 10 %; the interval is never narrower
            floor = {"round_trip_delay_s": 0.25 / recs[0].rate_hz, "velocity_bandwidth_hz": 0.10 * est[key]}[key]
            ci[key] = (min(lo_, est[key] - floor), max(hi_, est[key] + floor))
            method[key] = (
                "velocity_ref -> motor_velocity: the drive's PI loop on the rotor inertia, delayed (least squares)"
            )
    else:
        est["round_trip_delay_s"] = NOMINAL.drive.can_delay_s + NOMINAL.drive.sensor_delay_s
        est["velocity_bandwidth_hz"] = NOMINAL.drive.velocity_bandwidth_hz
        for key in ("round_trip_delay_s", "velocity_bandwidth_hz"):
            method[key] = (
                "nominal: open-loop trials send no velocity reference (the drive runs its current loop, and a "
                "stoop's smooth current command does not show a few ms of delay)"
            )

    # load cell from the tares (pooled over files: mean of the estimates)
    say("load cell: filter and noise from the force's spectrum (training cycles and upright tare)")
    lc = [load_cell_noise(r, sp.train) for r, sp in zip(recs, splits, strict=True)]
    lc_notes = sorted({force_path(r, sp.train).note for r, sp in zip(recs, splits, strict=True)})
    lc = [x for x in lc if np.isfinite(x[0])]
    if lc:
        arr = np.array(lc)
        est["lowpass_hz"], est["noise_rms_n"] = float(arr[:, 0].mean()), float(arr[:, 3].mean())
        ci["lowpass_hz"] = (float(arr[:, 1].min()), float(arr[:, 2].max()))
        ci["noise_rms_n"] = (float(arr[:, 4].min()), float(arr[:, 5].max()))
        joint = (
            "Whittle fit of the force's spectrum: in-trial above 200 Hz (the noise level and the transport) "
            "with the upright tare (the filter's corner); interval from Whittle's Fisher information"
        )
        notes = [n if n.startswith("Whittle") else f"{joint} ({n})" if n else joint for n in lc_notes]
        method["lowpass_hz"] = method["noise_rms_n"] = "; ".join(notes)
    else:
        est["lowpass_hz"], est["noise_rms_n"] = NOMINAL.load_cell.lowpass_hz, NOMINAL.load_cell.noise_rms_n
    # what the rig file states about its amplifier (the first file that states it) stands in for
    # a value the spectrum does not tell; screened now: the regressions below use the filter
    stated: dict[str, float] = {}
    for r in measured:
        for k, v in screen.stated_load_cell(r.attrs).items():
            stated.setdefault(k, v)
    rejected: dict[str, screen.Rejected] = {}
    _screen(est, ci, method, rejected, ("lowpass_hz", "noise_rms_n"), stated)

    say("transmission per direction: current against force")
    tx = [transmission(r, sp.train, est["lowpass_hz"]) for r, sp in zip(recs, splits, strict=True)]
    nominal = _drive_defaults()
    both_told = True
    for k in ("s_in", "s_out"):
        pooled, per_cycle = [t[0][k] for t in tx], [x for t in tx for x in t[1][k]]
        if branch_told(pooled, per_cycle):
            est[k] = float(np.mean(pooled))  # branch_told: every file's slope finite and positive
            ci[k] = _interval(est[k], per_cycle)
            method[k] = "current against force per direction of motion (regression)"
        else:
            est[k] = nominal[k]
            both_told = False
            method[k] = (
                "too little steady motion this way for the regression (an open-loop trial's motor barely turns "
                "while it pays out): nominal"
            )
    coulombs = [t[0]["coulomb"] for t in tx if math.isfinite(t[0]["coulomb"])]
    est["coulomb"] = float(np.mean(coulombs)) if coulombs and both_told else nominal["coulomb"]

    say("series stiffness, pay-out and slack: motor position against force and trunk angle")
    mu_theta = split_transmission(est["s_in"], est["s_out"])[0]
    st = [stiffness(r, sp.train, est["lowpass_hz"], imu_latency, mu_theta) for r, sp in zip(recs, splits, strict=True)]
    for k in st[0][0]:
        est[k] = float(np.mean([s[0][k] for s in st]))
        ci[k] = _interval(est[k], [x for s in st for x in s[1][k]])
        method[k] = "motor position against force and trunk angle (nonlinear regression)"
    est["damping_n_s_per_m"] = NOMINAL.interface.damping_n_s_per_m
    # the friction state's slip distance between the two branches (plant.md: delta 0.5-3 mm):
    # how fast the current changes branch at a reversal; only the simulation sees it
    est["slip_m"] = NOMINAL.cable.slip_distance_m

    def fit_drive(nuisance: Mapping[str, tuple[float, float]] | None = None) -> int:
        """:func:`refine_drive` around the plant ``est`` holds now; ``est`` and ``ci`` take its
        delay and bandwidth. Returns its batch evaluations."""
        fit = refine_drive(
            [recs[i] for i in closed],
            [splits[i].train for i in closed],
            {**_drive_defaults(), **est},
            nuisance=nuisance,
        )
        d, bw = fit.delay_s, fit.bandwidth_hz
        est["round_trip_delay_s"], est["velocity_bandwidth_hz"], est["command_share"] = d, bw, fit.command_share
        # the statistical interval of a nearly deterministic fit is far narrower than what the
        # fixed parts of the drive's replay (its load, the transport seen at 1 kHz) allow: it is
        # never narrower than a tenth of a tick and 5 % of the bandwidth (the spread of this fit
        # on simulated recordings of plants drawn across design/plant.md's ranges)
        floor_d, floor_b = 0.1 / recs[0].rate_hz, 0.05 * bw
        dci, bci = fit.delay_ci, fit.bandwidth_ci
        ci["round_trip_delay_s"] = (min(dci[0], d - floor_d), max(dci[1], d + floor_d))
        ci["velocity_bandwidth_hz"] = (min(bci[0], bw - floor_b), max(bci[1], bw + floor_b))
        ci["command_share"] = fit.share_ci
        return fit.evaluations

    if closed and refine_nfev > 0:
        say("drive: refining the velocity loop on batched replays of the recorded commands")
        drive_evals = fit_drive()  # the regressions' plant around the drive
        for key in ("round_trip_delay_s", "velocity_bandwidth_hz"):
            method[key] = (
                "least squares on batched simulated drives fed the recorded commands (high-passed motor "
                "velocity; started from the velocity_ref -> motor_velocity regression); cluster-robust interval"
            )
        method["command_share"] = (
            "the round trip split by a grid of batched simulated drives fed the recorded commands (high-passed "
            "motor velocity and current), each side within design/plant.md's 1-2 ms; interval from a bootstrap "
            "over the training cycles"
        )
    evaluations = drive_evals
    if refine_nfev > 0:
        say("refining in simulation (batched replays, scipy least_squares)")
        use = list(zip(recs, splits, strict=True))  # closed and open loop alike: a replay is either
        c0_before = est["c0_m"]
        est.setdefault("cable_stiffness_n_per_m", NOMINAL.cable.stiffness_n_per_m)
        est["coulomb"] = min(max(est["coulomb"], _COULOMB_START[0]), _COULOMB_START[1])
        alternatives = [
            {"coulomb": nominal["coulomb"]},
            {"c0_m": nominal["c0_m"]},
            {"coulomb": nominal["coulomb"], "c0_m": nominal["c0_m"]},
        ]
        values, rci, n_ev = refine(
            [u[0] for u in use], [u[1] for u in use], est, max_nfev=refine_nfev, alternatives=alternatives
        )
        evaluations += n_ev
        # slack = c0 - the pulley's first position: it moves with the refined offset
        est["slack_m"] += values["c0_m"] - c0_before
        ci["slack_m"] = (
            est["slack_m"] - (values["c0_m"] - rci["c0_m"][0]),
            est["slack_m"] + (rci["c0_m"][1] - values["c0_m"]),
        )
        method["slack_m"] = "the refined zero-stretch offset against the pulley's first recorded position"
        for k in values:
            est[k] = values[k]
            ci[k] = rci[k]
            method[k] = (
                (method.get(k, "") + "; " if k in method else "")
                + "simulation least squares (cluster-robust, with "
                + _HELD_NOTE
                + ")"
            )
            if k in ("damping_n_s_per_m", "slip_m"):
                method[k] = "simulation least squares on the training cycles (cluster-robust, with " + _HELD_NOTE + ")"
        for f_ in SERIES_AT_N:
            method[f"series_stiffness_{int(f_)}n"] = (
                "from the refined interface and cable stiffness (delta method, with " + _HELD_NOTE + ")"
            )

    if closed and refine_nfev > 0:
        # the drive again, now around the refined plant: its first fit held the rest at the
        # regressions' values, whose errors it absorbed (delay and bandwidth trade off)
        say("drive: refining the velocity loop again around the refined plant")
        evaluations += fit_drive(DRIVE_NUISANCE)
        for key in ("round_trip_delay_s", "velocity_bandwidth_hz"):
            method[key] += (
                "; refit around the refined plant, the interval with the current loop's and the viscous "
                "friction's spread (held nominal)"
            )
        method["command_share"] += "; refit around the refined plant"

    _screen(est, ci, method, rejected, tuple(k for k in SCREENED if k not in rejected), stated)
    twin = params_of(est)
    say("replaying the held-out cycles on the twin and on the nominal plant")
    per_file_fit = []
    for r, sp in zip(recs, splits, strict=True):
        sims = simulate(r, [mean_plant(twin), mean_plant(NOMINAL)])
        twin_f, nominal_f = (fits(r.signals, sm.signals, sp.hold) for sm in sims)
        stops = {"twin": sims[0].stop_reason, "nominal": sims[1].stop_reason}
        per_file_fit.append(FileFit(str(r.path), list(sp.hold), twin_f, nominal_f, stops))
    twin_fit = {k: float(np.mean([f.twin[k] for f in per_file_fit])) for k in per_file_fit[0].twin}
    nominal_fit = {k: float(np.mean([f.nominal[k] for f in per_file_fit])) for k in per_file_fit[0].nominal}

    flat = plant_flat(est)
    parameters, lumped = _report(est, ci, method, flat)
    pf = PlantFile(
        plant=nest(flat),
        parameters=parameters,
        lumped=lumped,
        fit=Fit(cycles=tuple(splits[0].hold), twin=twin_fit, nominal=nominal_fit),
        sources=tuple(Source(r.path.name, r.sha256, tuple(sp.train)) for r, sp in zip(recs, splits, strict=True)),
        software_version=__version__,
        created_utc=now_utc(),
        notes=(
            "Identified by exo identify from /signals, /tare and the protocol only. Fit % on the held-out "
            "cycles (fit.cycles of each source: the cycles not in cycles_used). A replay is the twin's mean "
            "prediction (the per-cycle spread of the sheath bend, the load-cell noise and the current noise set to "
            "zero). " + _motion_note(measured, motions)
        ),
    )
    return Identified(pf, per_file_fit, evaluations, est, rejected)


#: the named estimates screened (``twin.screen``: interval within a factor of 2, estimate inside
#: design/plant.md's range) and the [plant] key whose range applies (None: a lumped quantity,
#: the factor alone). The zero-stretch offset and the slack are positions whose zero is arbitrary:
#: a ratio of their interval's ends means nothing, they are not screened. The interface's two
#: stiffness terms are screened together on the series stiffness they make (what is told).
SCREENED: dict[str, str | None] = {
    "lowpass_hz": "load_cell.lowpass_hz",
    "noise_rms_n": "load_cell.noise_rms_n",
    "velocity_bandwidth_hz": "drive.velocity_bandwidth_hz",
    "cable_stiffness_n_per_m": "cable.stiffness_n_per_m",
    "damping_n_s_per_m": "interface.damping_n_s_per_m",
    "slip_m": "cable.slip_distance_m",
    "coulomb": "motor.coulomb_nm",
    "s_in": None,
    "s_out": None,
    "round_trip_delay_s": None,
    "payout_m_per_rad": None,
    "series_stiffness_150n": None,
}
#: what falls back with a screened value: the values derived from it
_WITH = {
    "round_trip_delay_s": ("command_share",),
    "series_stiffness_150n": ("k_low_scaled_n_per_m", "stiffening_scaled_per_m", "series_stiffness_50n"),
}


def _screen(
    est: dict[str, float],
    ci: dict[str, tuple[float, float]],
    method: dict[str, str],
    rejected: dict[str, screen.Rejected],
    names: Sequence[str],
    stated: Mapping[str, float],
) -> None:
    """Screen the estimates ``names`` that have an interval (``twin.screen``); a rejected one (and
    what is derived from it, ``_WITH``) is set to its nominal or stated value, without an
    interval, its method saying why. In place."""
    nominal = true_named(NOMINAL)
    nominal.update(true_lumped(NOMINAL))
    for name in names:
        if name not in est or name not in ci:
            continue
        key = SCREENED.get(name)
        r = screen.screen(est[name], ci[name], plant_spread(key) if key else None, nominal[name], stated.get(name))
        if r is None:
            continue
        rejected[name] = r
        for k in (name, *_WITH.get(name, ())):
            if k in est:
                est[k] = r.kept if k == name else nominal[k]
            ci.pop(k, None)
            method[k] = r.method() if k == name else f"nominal: {name} not identified ({r.reason})"


def _motion_note(recs: Sequence[Recording], motions: Sequence[motion.AnchoredAngle]) -> str:
    """The plant file's sentence on the motion the fits replayed."""
    parts = [
        f"{r.path.name}: gyro-anchored, {math.degrees(m.rms_difference_rad):.2f} deg RMS from the fused angle"
        if m.used
        else f"{r.path.name}: the measured angle ({m.reason})"
        for r, m in zip(recs, motions, strict=True)
    ]
    return (
        "The fits let the simulated wearer follow the gyro's rate integrated over each cycle and anchored to "
        "the fused angle at the upright cycle boundaries (twin.motion; the held-out replay too): "
        + "; ".join(parts)
        + "."
    )


def _ci(ci: dict[str, tuple[float, float]], k: str) -> tuple[float | None, float | None]:
    lo, hi = ci.get(k, (float("nan"), float("nan")))
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return None, None
    return float(lo), float(hi)


def _report(
    est: dict[str, float], ci: dict[str, tuple[float, float]], method: dict[str, str], flat: dict[str, float]
) -> tuple[dict[str, Estimate], dict[str, Lumped]]:
    """What each [plant] value is: an identified estimate, a split of a lumped one, or nominal."""
    params: dict[str, Estimate] = {}
    lumped: dict[str, Lumped] = {}

    def direct(key: str, name: str, scale: float = 1.0) -> None:
        lo, hi = _ci(ci, name)
        if lo is None or hi is None or name not in method:
            params[key] = Estimate(flat[key], method=method.get(name, "nominal"))
            return
        params[key] = Estimate(flat[key], lo * scale, hi * scale, method[name])

    direct("load_cell.lowpass_hz", "lowpass_hz")
    direct("load_cell.noise_rms_n", "noise_rms_n")
    direct("drive.velocity_bandwidth_hz", "velocity_bandwidth_hz")
    if "cable_stiffness_n_per_m" in method:
        direct("cable.stiffness_n_per_m", "cable_stiffness_n_per_m")
    else:
        params["cable.stiffness_n_per_m"] = Estimate(
            flat["cable.stiffness_n_per_m"],
            method="nominal",
            assumed="not separable from the interface's stiffness without the simulation's refinement",
        )
    direct("interface.damping_n_s_per_m", "damping_n_s_per_m")
    direct("cable.slip_distance_m", "slip_m")
    direct("cable.initial_slack_m", "slack_m")
    if "command_share" in ci and "round_trip_delay_s" in ci:
        # each side from the round trip and the command side's share: the interval is the box of
        # the two intervals (conservative: their errors are taken as the worst combination)
        (s_lo, s_hi), (d_lo, d_hi) = ci["command_share"], ci["round_trip_delay_s"]
        how = method.get("command_share", "the round trip's command-side share, fitted with it")
        params["drive.can_delay_s"] = Estimate(flat["drive.can_delay_s"], s_lo * d_lo, s_hi * d_hi, how)
        params["drive.sensor_delay_s"] = Estimate(
            flat["drive.sensor_delay_s"], (1.0 - s_hi) * d_lo, (1.0 - s_lo) * d_hi, how
        )
    else:
        half = "split equally between can_delay_s and sensor_delay_s (only their sum, the round trip, is told)"
        for key in ("drive.can_delay_s", "drive.sensor_delay_s"):
            params[key] = Estimate(flat[key], method="split of the lumped round_trip_delay_s", assumed=half)
    tx_assumed = (
        "only the two branch slopes are told (mu Theta and the gear efficiencies act together); split with "
        "motor.gear_efficiency_driving nominal and cable.sheath_bend_rad nominal"
    )
    for key in ("cable.mu", "motor.gear_efficiency_driving", "motor.gear_efficiency_backdriven"):
        params[key] = Estimate(
            flat[key], method="split of the lumped transmission_in / transmission_out", assumed=tx_assumed
        )
    k_assumed = "interface.stiffness_scale = 1: only k_low x scale and stiffening x scale are told"
    params["interface.stiffness_low_n_per_m"] = Estimate(
        flat["interface.stiffness_low_n_per_m"], method="lumped k_low_scaled", assumed=k_assumed
    )
    params["interface.stiffening_per_m"] = Estimate(
        flat["interface.stiffening_per_m"], method="lumped stiffening_scaled", assumed=k_assumed
    )
    params["interface.stiffness_scale"] = Estimate(1.0, method="assumed", assumed=k_assumed)
    g_assumed = (
        "interface.bending_ratio nominal: only the pay-out per radian of trunk flexion (gamma x cable per bend) is told"
    )
    params["interface.cable_per_bend_m_per_rad"] = Estimate(
        flat["interface.cable_per_bend_m_per_rad"], method="split of lumped payout_m_per_rad", assumed=g_assumed
    )
    t_assumed = "motor.backlash_rad nominal: only the zero-stretch offset c0 = backlash/2 - T0/k_b is told"
    params["cable.pretension_n"] = Estimate(
        flat["cable.pretension_n"], method="split of lumped zero_stretch_offset_m", assumed=t_assumed
    )
    if _ci(ci, "coulomb")[0] is not None and "coulomb" in method:
        direct("motor.coulomb_nm", "coulomb")
    else:
        params["motor.coulomb_nm"] = Estimate(
            flat["motor.coulomb_nm"],
            method=method["coulomb"]
            if method.get("coulomb", "").startswith("not identified")
            else "intercepts of current against force (no interval)",
        )
    params["cable.sheath_bend_cycle_variation"] = Estimate(0.0, method="assumed", assumed="a replay is the mean plant")

    def lump(name: str, key: str, unit: str, meaning: str, m: str | None = None) -> None:
        lo, hi = _ci(ci, key)
        lumped[name] = Lumped(est[key], lo, hi, m or method.get(key, "nominal"), unit=unit, meaning=meaning)

    lump(
        "transmission_in",
        "s_in",
        "1",
        "motor-end torque per N at the exo end x G/r, reeling in: exp(mu Theta) / eta_driving",
    )
    lump("transmission_out", "s_out", "1", "the same paying out: exp(-mu Theta) x eta_backdriven")
    lump("round_trip_delay_s", "round_trip_delay_s", "s", "drive.can_delay_s + drive.sensor_delay_s")
    lump(
        "payout_m_per_rad",
        "payout_m_per_rad",
        "m/rad",
        "cable paid out per radian of trunk flexion: bending_ratio x cable_per_bend",
    )
    # refined together with the cable's stiffness, each has an interval (wide where the three
    # trade off: the series stiffness below is what the recordings tell best)
    lump(
        "k_low_scaled_n_per_m",
        "k_low_scaled_n_per_m",
        "N/m",
        "interface stiffness at zero force: stiffness_low x stiffness_scale",
    )
    lump(
        "stiffening_scaled_per_m",
        "stiffening_scaled_per_m",
        "1/m",
        "interface stiffening: stiffening_per_m x stiffness_scale",
    )
    for f_ in SERIES_AT_N:
        name = f"series_stiffness_{int(f_)}n"
        lump(name, name, "N/m", f"tangent stiffness pulley-to-back at {f_:g} N: interface in series with the cable")
    lump("zero_stretch_offset_m", "c0_m", "m", "backlash/2 x pulley radius - pretension / cable stiffness")
    return params, lumped


def true_lumped(p: SimParams) -> dict[str, float]:
    """The lumped quantities of a known plant (for tests: what identification should find)."""
    theta = p.cable.mu * p.cable.sheath_bend_rad
    return {
        "transmission_in": math.exp(theta) / p.motor.gear_efficiency_driving,
        "transmission_out": math.exp(-theta) * p.motor.gear_efficiency_backdriven,
        "round_trip_delay_s": p.drive.can_delay_s + p.drive.sensor_delay_s,
        "payout_m_per_rad": p.interface.bending_ratio * p.interface.cable_per_bend_m_per_rad,
        "k_low_scaled_n_per_m": p.interface.stiffness_low_n_per_m * p.interface.stiffness_scale,
        "stiffening_scaled_per_m": p.interface.stiffening_per_m * p.interface.stiffness_scale,
        **{
            f"series_stiffness_{int(f_)}n": series_stiffness(
                p.interface.stiffness_low_n_per_m * p.interface.stiffness_scale,
                p.interface.stiffening_per_m * p.interface.stiffness_scale,
                p.cable.stiffness_n_per_m,
                f_,
            )
            for f_ in SERIES_AT_N
        },
        "zero_stretch_offset_m": 0.5 * p.motor.backlash_rad * p.motor.pulley_radius_m
        - p.cable.pretension_n / p.cable.stiffness_n_per_m,
        "cable.stiffness_n_per_m": p.cable.stiffness_n_per_m,
        "cable.initial_slack_m": p.cable.initial_slack_m,
        "drive.velocity_bandwidth_hz": p.drive.velocity_bandwidth_hz,
        "drive.can_delay_s": p.drive.can_delay_s,
        "drive.sensor_delay_s": p.drive.sensor_delay_s,
        "drive.velocity_integral_ratio": p.drive.velocity_integral_ratio,
        "interface.damping_n_s_per_m": p.interface.damping_n_s_per_m,
        "cable.slip_distance_m": p.cable.slip_distance_m,
        "motor.coulomb_nm": p.motor.coulomb_nm,
        "load_cell.lowpass_hz": p.load_cell.lowpass_hz,
        "load_cell.noise_rms_n": p.load_cell.noise_rms_n,
    }


def true_named(p: SimParams) -> dict[str, float]:
    """The named estimates of a known plant, as :func:`params_of` takes them (for tests and
    benchmarks: the plant around a fit set to the truth)."""
    tl = true_lumped(p)
    rt = tl["round_trip_delay_s"]
    return {
        "s_in": tl["transmission_in"],
        "s_out": tl["transmission_out"],
        "coulomb": p.motor.coulomb_nm,
        "cable_stiffness_n_per_m": p.cable.stiffness_n_per_m,
        "c0_m": tl["zero_stretch_offset_m"],
        "slack_m": p.cable.initial_slack_m,
        "k_low_scaled_n_per_m": tl["k_low_scaled_n_per_m"],
        "stiffening_scaled_per_m": tl["stiffening_scaled_per_m"],
        "payout_m_per_rad": tl["payout_m_per_rad"],
        "velocity_bandwidth_hz": p.drive.velocity_bandwidth_hz,
        "round_trip_delay_s": rt,
        "command_share": p.drive.can_delay_s / rt,
        "lowpass_hz": p.load_cell.lowpass_hz,
        "noise_rms_n": p.load_cell.noise_rms_n,
        "damping_n_s_per_m": p.interface.damping_n_s_per_m,
        "slip_m": p.cable.slip_distance_m,
        "current_bandwidth_hz": p.drive.current_bandwidth_hz,
        "viscous_nm_s_per_rad": p.motor.viscous_nm_s_per_rad,
        "imu_latency_s": p.imu.latency_s,
    }
