"""Prescribed force references for bench experiments: a pure function of time.

A bench trial (design/metrics.md "Bench experiments") turns the impedance law off and drives the
force loop with a reference r(t) laid on the protocol clock (:mod:`exo_cli.run.cues`):

- before the first cycle (the lead-in: tare, then the loop's own ramp-in) r holds its start
  level: ``bias_n`` (chirp, multisine) or ``bias_n - amplitude_n`` (steps);
- cycle c (``cycle`` in the trial file) is one excitation of ``T = flexion_s + extension_s``:
  a logarithmic chirp, a multisine periodic in T, or a step up (phase 0, ``flexion_s``) and a
  step down (phase 1, ``extension_s``);
- after the last cycle (the lead-out) r ramps from its start level to 0 over
  ``min(ramp_s, lead_out_s)`` and stays there (a cable only pulls; the slack guard holds it).

Every parameter is packed once (:func:`pack_reference`) into one fixed-length row; the compiled
:func:`reference_at` evaluates it in O(1) memory and O(tones) time per tick, so a trial of any
length costs no table. The chirp's stop frequency is moved (by less than 1 / (T (f1 - f0)) in
relative terms) so that every sweep ends on a whole number of periods: the reference is
continuous from one cycle to the next and into the lead-out; the multisine starts where it is
nearest zero, for the same reason.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numpy.typing import NDArray

from exo_cli.protocol.schema import ReferenceConfig, TimingConfig

# fmt: off
(
    F_KIND, F_BIAS, F_AMP, F_LEAD_IN, F_CYCLE_S, F_FLEXION_S, F_CYCLES, F_RAMP_OUT_S,
    F_F0, F_K, F_F1, F_N_TONES, F_SHIFT_S, F_TONES,
) = range(14)
# fmt: on
MAX_TONES = 64
N_REF = F_TONES + 3 * MAX_TONES  #: tone i: angular frequency, amplitude, phase at F_TONES + 3 i

KIND_IMPEDANCE, KIND_CHIRP, KIND_MULTISINE, KIND_STEPS = 0.0, 1.0, 2.0, 3.0
KINDS = {"impedance": KIND_IMPEDANCE, "chirp": KIND_CHIRP, "multisine": KIND_MULTISINE, "steps": KIND_STEPS}


def chirp_stop_hz(f0_hz: float, f1_hz: float, sweep_s: float) -> float:
    """The stop frequency nearest ``f1_hz`` for which a logarithmic sweep from ``f0_hz`` over
    ``sweep_s`` turns through a whole number of periods: its phase is
    2 pi T (f1 - f0) / ln(f1 / f0) (the integral of f0 exp(k t), k = ln(f1/f0) / T)."""

    def turns(f1: float) -> float:
        return sweep_s * (f1 - f0_hz) / math.log(f1 / f0_hz)

    n = max(1, round(turns(f1_hz)))
    lo, hi = f0_hz * (1 + 1e-9), f1_hz
    while turns(hi) < n:
        hi *= 1.5
    from scipy.optimize import brentq  # here, not at the top: 0.5 s of every run-trial's start-up

    return float(brentq(lambda f: turns(f) - n, lo, hi, xtol=1e-12))


def multisine_tones(cfg: ReferenceConfig, cycle_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Tone frequencies (Hz, harmonics of 1 / cycle_s, log-spaced between f_start_hz and
    f_stop_hz, duplicates dropped) and Schroeder phases -pi k (k - 1) / N (Schroeder, IEEE
    Trans. Inf. Theory 1970: a flat spectrum with a low crest factor)."""
    lo, hi = cfg.f_start_hz * cycle_s, cfg.f_stop_hz * cycle_s
    harmonics = np.unique(np.maximum(1, np.round(np.geomspace(lo, hi, cfg.tones))))
    n = harmonics.size
    k = np.arange(1, n + 1)
    return harmonics / cycle_s, -np.pi * k * (k - 1) / n


def _multisine_raw(
    freq_hz: NDArray[np.float64], phase: NDArray[np.float64], t: NDArray[np.float64]
) -> NDArray[np.float64]:
    out = np.zeros_like(t)
    for f, ph in zip(freq_hz, phase, strict=True):
        out += np.sin(2 * np.pi * f * t + ph)
    return out


def pack_reference(cfg: ReferenceConfig, timing: TimingConfig) -> NDArray[np.float64]:
    """The reference of ``cfg`` on the protocol clock of ``timing`` as one row (``F_*``)."""
    ref = np.zeros(N_REF)
    ref[F_KIND] = KINDS[cfg.kind]
    if cfg.kind == "impedance":
        return ref
    cycle_s = timing.cycle_s
    ref[F_BIAS] = cfg.bias_n
    ref[F_AMP] = cfg.amplitude_n
    ref[F_LEAD_IN] = timing.lead_in_s
    ref[F_CYCLE_S] = cycle_s
    ref[F_FLEXION_S] = timing.flexion_s
    ref[F_CYCLES] = timing.cycles
    ref[F_RAMP_OUT_S] = min(timing.ramp_s, timing.lead_out_s)
    if cfg.kind == "chirp":
        f1 = chirp_stop_hz(cfg.f_start_hz, cfg.f_stop_hz, cycle_s)
        ref[F_F0] = cfg.f_start_hz
        ref[F_F1] = f1
        ref[F_K] = math.log(f1 / cfg.f_start_hz) / cycle_s
    elif cfg.kind == "multisine":
        freq, phase = multisine_tones(cfg, cycle_s)
        # peak over one period on a grid 4x finer than the control ticks, then scale to amplitude_n
        grid = np.arange(int(math.ceil(cycle_s * timing.rate_hz * 4))) / (4 * timing.rate_hz)
        raw = _multisine_raw(freq, phase, grid)
        scale = cfg.amplitude_n / float(np.max(np.abs(raw)))
        # start where the sum is nearest zero (and rising): continuous with the bias around it
        rising = np.gradient(raw) > 0
        candidates = np.where(rising, np.abs(raw), np.inf)
        shift = float(grid[int(np.argmin(candidates))])
        ref[F_N_TONES] = freq.size
        ref[F_SHIFT_S] = shift
        for i in range(freq.size):
            ref[F_TONES + 3 * i] = 2 * math.pi * freq[i]
            ref[F_TONES + 3 * i + 1] = scale
            ref[F_TONES + 3 * i + 2] = phase[i]
    return ref


@nb.njit(cache=True)
def reference_at(t: float, ref: np.ndarray) -> float:
    """The prescribed force reference (N) at protocol time ``t`` (s from the trial's start);
    NaN for the impedance kind (the reference comes from the impedance law)."""
    kind = ref[F_KIND]
    if kind == KIND_IMPEDANCE:
        return math.nan
    bias, amp = float(ref[F_BIAS]), float(ref[F_AMP])
    start = bias - amp if kind == KIND_STEPS else bias
    tau = t - ref[F_LEAD_IN]
    if tau < 0.0:
        return float(start)
    cycle_s = float(ref[F_CYCLE_S])
    c = math.floor(tau / cycle_s)
    if c >= ref[F_CYCLES]:
        u = tau - ref[F_CYCLES] * cycle_s
        ramp = float(ref[F_RAMP_OUT_S])
        if ramp <= 0.0:
            return 0.0
        return float(start * max(0.0, 1.0 - u / ramp))
    w = float(tau - c * cycle_s)
    if kind == KIND_STEPS:
        return bias + amp if w < ref[F_FLEXION_S] else bias - amp
    if kind == KIND_CHIRP:
        k = float(ref[F_K])
        phase = 2.0 * math.pi * float(ref[F_F0]) * (math.exp(k * w) - 1.0) / k
        return bias + amp * math.sin(phase)
    total = 0.0
    ws = w + ref[F_SHIFT_S]
    for i in range(int(ref[F_N_TONES])):
        j = F_TONES + 3 * i
        total += ref[j + 1] * math.sin(ref[j] * ws + ref[j + 2])
    return bias + total


@nb.njit(cache=True)
def _series(t: np.ndarray, ref: np.ndarray, out: np.ndarray) -> None:
    for i in range(t.size):
        out[i] = reference_at(t[i], ref)


def reference_series(ref: NDArray[np.float64], t_s: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`reference_at` at every time of ``t_s`` (analysis, figures and tests)."""
    t = np.ascontiguousarray(t_s, dtype=np.float64)
    out = np.empty_like(t)
    _series(t, ref, out)
    return out


def instantaneous_frequency_hz(ref: NDArray[np.float64], t_s: NDArray[np.float64]) -> NDArray[np.float64]:
    """The chirp's instantaneous frequency f0 exp(k w) at times ``t_s`` inside the cycles (NaN
    outside them and for other kinds): which frequency the sweep excites when."""
    t = np.asarray(t_s, dtype=np.float64)
    out = np.full(t.shape, np.nan)
    if ref[F_KIND] != KIND_CHIRP:
        return out
    tau = t - ref[F_LEAD_IN]
    inside = (tau >= 0) & (tau < ref[F_CYCLES] * ref[F_CYCLE_S])
    w = np.mod(tau, ref[F_CYCLE_S])
    out[inside] = ref[F_F0] * np.exp(ref[F_K] * w[inside])
    return out
