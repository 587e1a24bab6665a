"""Stage 1 of identification (``exo_cli.twin.identify``): the direct regressions on what the
signals show nearly directly, each repeated per cycle so that the spread over cycles gives the
95 % interval: the load-cell filter and noise from the force's spectrum (Whittle's likelihood,
the force's path told from the file), the velocity loop and round-trip delay, the transmission
per direction of motion, and the series stiffness, pay-out and zero-stretch offset."""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from exo_cli.twin.intervals import NOMINAL
from exo_cli.twin.replay import (
    Recording,
    _zero_phase_lowpass,
    cycle_mask,
)


def branch_told(pooled: Sequence[float], per_cycle: Sequence[float]) -> bool:
    """Whether a branch's regression of current against force tells its transmission: a positive
    slope in every file and in at least 3 cycles, their spread within half the mean (a closed-loop
    stoop's spread is 2-5 %; an open-loop one's paying-out branch, with a few hundred samples of
    steady motion, gives slopes of either sign)."""
    v = np.asarray([x for x in per_cycle if math.isfinite(x)])
    if not pooled or not all(math.isfinite(x) and x > 0.0 for x in pooled) or v.size < 3 or np.any(v <= 0.0):
        return False
    return float(np.std(v, ddof=1)) <= 0.5 * float(np.mean(v))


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


@functools.cache
def _linear_design(n: int) -> tuple[np.ndarray, Any, int, int, float]:
    """``scipy.signal.detrend``'s linear design matrix for ``n`` samples and the LAPACK least
    squares (gelsd) that ``scipy.linalg.lstsq`` calls on it, with the same workspace and cutoff."""
    from scipy.linalg import lapack

    a = np.ones((n, 2))
    a[:, 0] = np.arange(1, n + 1, dtype=np.float64) / n
    gelsd, gelsd_lwork = lapack.get_lapack_funcs(("gelsd", "gelsd_lwork"), (a, a))
    cond = float(np.finfo(np.float64).eps)
    # the workspace query lstsq makes (float64: the sizes come back exact, as lstsq rounds them)
    work, iwork, info = gelsd_lwork(n, 2, 1, cond)
    if info != 0:
        raise ValueError(f"LAPACK's gelsd workspace query failed: {info}")
    return a, gelsd, int(work), int(iwork), cond


def _linear_detrend(x: np.ndarray) -> np.ndarray:
    """``scipy.signal.detrend(x, type="linear")`` of one Welch segment, the same arithmetic (the
    same gelsd call, then x - A @ coef) without lstsq's checks: Welch's spectrum calls it once
    per segment, and scipy's own detrend, at 0.2 ms a call, was 70 % of the load-cell fit
    (tests/twin/test_load_cell_path.py: equal to scipy's bit for bit)."""
    a, gelsd, lwork, iwork, cond = _linear_design(x.shape[-1])
    b = np.array(x, dtype=np.float64).reshape(-1, 1)
    coef, _, _, info = gelsd(a, b, lwork, iwork, cond, False, False)
    if info != 0:  # what lstsq would raise on: let scipy's own detrend say it
        from scipy.signal import detrend

        return np.asarray(detrend(x, type="linear"))
    return np.asarray((b - a @ coef[:2]).reshape(x.shape))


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
            fr, p_ = welch(seg, fs=1.0, nperseg=256, detrend=_linear_detrend)  # detrend="linear"
            pw = p_ * seg.size if pw is None else pw + p_ * seg.size
            n_w += seg.size
        if pw is None:
            return nan6
        pw = pw / n_w
        # the independent periodogram ordinates each Welch bin stands for: n_w / 256 (the band's
        # bins then carry as many as the raw periodogram of the same samples has). Half-overlapping
        # segments, n_w / 128 of them, count every sample twice: the in-trial band outweighed the
        # tare twice over, and the intervals were too narrow (a 50 Hz, 0.1 N load cell's 95 %
        # interval held it in 79 % of 200 simulated draws, 88 % now; its estimate's SD 10 -> 8 Hz)
        k_w = n_w / 256.0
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
