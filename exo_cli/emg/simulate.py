"""The simulated subject's surface EMG (design/emg.md "Simulated EMG").

Per channel c, at :data:`FS_HZ` = 2000 Hz (two samples per 1 kHz control tick), computed after
the trial from its ``/truth`` arrays (not per tick: the control loop never pays for it):

- activation a0(t) = F_e(t) / F_e,mvc: F_e the corrected eq. 9 (models.md;
  :func:`exo_cli.models.biomechanics.spine_loads`) from the *true* trunk angle, the load and the
  *true* force on the back (true exo-end cable tension through the paper's transmission, ratio 1:
  :class:`~exo_cli.models.params.Transmission`), the body scaled to the subject
  (:meth:`~exo_cli.models.params.BodyParams.for_subject`); F_e,mvc = M_mvc / D_e, the subject's
  maximal extension moment over the erector arm;
- flexion-relaxation (Koopman 2019; Floyd & Silver 1955): above ``fr_onset`` (0.85-0.95) of the
  subject's peak flexion a falls smoothly (a smoothstep reaching its end at the peak) to
  ``fr_level`` (10-30 %) of its value;
- concentric factor (Dolan & Adams 1993, J Biomech 26:513): x (1 + c w_ext / w_peak), w_ext the
  extension speed (true angle falling), w_peak the trial's peak extension speed, c in 0.1-0.4;
- a = clip(., 0, 1.2): ``/truth/emg_activation``;
- raw = g_c (a + n_sd) w + baseline: w unit-variance Gaussian noise band-limited to 20-450 Hz
  (4th-order Butterworth band-pass), g_c 0.2-1 mV at a = 1, n_sd = k_c a v(t) with v white unit
  Gaussian and k_c 5-15 %, baseline white Gaussian 2-5 uV RMS (Shwedyk et al. 1977; Furui et
  al. 2017); optional mains (50/60 Hz) and ECG (1-1.5 Hz QRS-like pulses, 20-100 uV), off by
  default (``[emg.simulated]`` of the protocol... see :class:`SimEmgOptions`).

The MVC protocol (kind ``mvc``): the subject lies prone, the device never moves, and each
effort (phase 0 of each "cycle", 5 s) is a maximal voluntary contraction: the activation rises
over 1 s (raised cosine) to a = 1, holds, and relaxes over the effort's last second; between
efforts a = 0 (baseline noise only). a = 1 means F_e = F_e,mvc: the efforts imply the subject's
maximal extensor force (M_mvc / D_e), so a lifting trial's %MVC of the same subject and seed
is 100 x its activation, up to the pipeline's noise.

Every constant is drawn per subject from these ranges with a generator seeded by the seed and
the subject id only (:func:`draw_constants`), never by the protocol, so a subject's MVC trial and
lifting trials of one seed share their electrode gains; the constants are stated in the file
(``config_json["emg_simulated"]``). The noise realisation also depends on the protocol's name
and the trial's configuration.
This model only makes the pipeline testable end to end; it predicts nothing about real muscles.
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numba as nb
import numpy as np
from numpy.typing import NDArray

from exo_cli.models.biomechanics import exo_force_n, spine_loads
from exo_cli.models.params import BodyParams, Transmission

Array = NDArray[np.float64]

FS_HZ = 2000.0  #: design/emg.md: 2000 Hz, two samples per control tick
NOISE_BAND_HZ = (20.0, 450.0)  #: design/emg.md: w(t) band-limited to 20-450 Hz, 4th order
ACTIVATION_MAX = 1.2  #: design/emg.md: a = clip(F_e / F_e,mvc, 0, 1.2)
#: ranges of design/emg.md, and [E] the subject's maximal trunk-extension moment: healthy adults
#: produce 150-350 N m isometric (e.g. McGill, Low Back Disorders; Graves et al. 1990); a middle
#: range keeps the stoop's activation below 1.2
RANGES: dict[str, tuple[float, float]] = {
    "mvc_moment_nm": (200.0, 320.0),
    "fr_onset": (0.85, 0.95),
    "fr_level": (0.10, 0.30),
    "concentric_c": (0.1, 0.4),
    "gain_v": (0.2e-3, 1.0e-3),
    "sd_noise": (0.05, 0.15),
    "baseline_v_rms": (2e-6, 5e-6),
    "ecg_rate_hz": (1.0, 1.5),
}
MVC_RAMP_S = 1.0  #: rise and relaxation of a simulated MVC effort
_STREAM_KEY = 0x454D47  # "EMG": the draw's own stream, apart from the plant's
#: w(t)'s band-pass, ``scipy.signal.butter(4, [20, 450], "bandpass", fs=2000, output="sos")``
#: (design/emg.md), written out so that ``exo run-trial`` does not import scipy.signal for it
#: (0.5 s of CPU, a third of a simulated 10-cycle trial); tests/emg check it against scipy
NOISE_SOS = np.array(
    [
        (
            0.058512708571376006,
            0.11702541714275201,
            0.058512708571376006,
            1.0,
            -0.23229445475416327,
            0.0584632902836265,
        ),
        (1.0, 2.0, 1.0, 1.0, -0.24489098121705158, 0.4773969314979959),
        (1.0, -2.0, 1.0, 1.0, -1.8805833029749925, 0.8848214006208994),
        (1.0, -2.0, 1.0, 1.0, -1.9516001944028154, 0.9555335061459913),
    ]
)


@nb.njit(cache=True)
def sosfilt(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> np.ndarray:
    """Second-order sections along axis 0 of ``x`` (N x C), transposed direct form II as
    ``scipy.signal.sosfilt`` computes it; ``zi`` (sections x 2 x C) is the state, updated in
    place. For the simulator only (tests/emg compare it with scipy); the analysis filters with
    scipy (exo_cli.emg.process)."""
    y = np.empty_like(x)
    for c in range(x.shape[1]):
        for i in range(x.shape[0]):
            v = x[i, c]
            for s in range(sos.shape[0]):
                b0, b1, b2, a1, a2 = sos[s, 0], sos[s, 1], sos[s, 2], sos[s, 4], sos[s, 5]
                out = b0 * v + zi[s, 0, c]
                zi[s, 0, c] = b1 * v - a1 * out + zi[s, 1, c]
                zi[s, 1, c] = b2 * v - a2 * out
                v = out
            y[i, c] = v
    return y


@dataclass(frozen=True)
class SimEmgOptions:
    """Optional contamination of the simulated EMG (design/emg.md: off by default)."""

    mains_hz: float = 0.0  #: 0 (off), 50 or 60
    mains_v: float = 20e-6  #: amplitude of the mains sine when on
    ecg_v: float = 0.0  #: 0 (off), or the QRS amplitude (20-100 uV)


@dataclass(frozen=True)
class SubjectEmg:
    """The constants of one simulated subject's EMG, per subject and per channel."""

    subject: str
    seed: int
    mvc_moment_nm: float
    fr_onset: float
    fr_level: float
    concentric_c: float
    ecg_rate_hz: float
    labels: tuple[str, ...]
    gain_v: tuple[float, ...]
    sd_noise: tuple[float, ...]
    baseline_v_rms: tuple[float, ...]

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["ranges"] = {k: list(v) for k, v in RANGES.items()}
        d["source"] = "design/emg.md 'Simulated EMG'; drawn from the subject id and the seed only"
        return d


def _uniform(rng: np.random.Generator, key: str, size: int | None = None) -> Any:
    lo, hi = RANGES[key]
    return rng.uniform(lo, hi, size)


def subject_key(subject: str) -> int:
    """A stable number for a subject id (crc32: the same in every process and version)."""
    return zlib.crc32(subject.encode("utf-8"))


def draw_constants(subject: str, seed: int, labels: Sequence[str]) -> SubjectEmg:
    """The subject's constants: drawn from the seed and the subject id only. Channel constants
    are drawn per label (a channel keeps its gains whatever the montage's order)."""
    rng = np.random.default_rng([_STREAM_KEY, seed, subject_key(subject)])
    subj = {
        k: float(_uniform(rng, k)) for k in ("mvc_moment_nm", "fr_onset", "fr_level", "concentric_c", "ecg_rate_hz")
    }
    per: dict[str, list[float]] = {"gain_v": [], "sd_noise": [], "baseline_v_rms": []}
    for label in labels:
        r = np.random.default_rng([_STREAM_KEY, seed, subject_key(subject), subject_key(label)])
        for k in per:
            per[k].append(float(_uniform(r, k)))
    return SubjectEmg(
        subject=subject,
        seed=seed,
        labels=tuple(labels),
        gain_v=tuple(per["gain_v"]),
        sd_noise=tuple(per["sd_noise"]),
        baseline_v_rms=tuple(per["baseline_v_rms"]),
        **subj,
    )


def _smoothstep(x: Array) -> Array:
    u = np.clip(x, 0.0, 1.0)
    return np.asarray(u * u * (3.0 - 2.0 * u))


def stoop_activation(
    time_s: Array,
    true_angle_rad: Array,
    true_tension_n: Array,
    body: BodyParams,
    constants: SubjectEmg,
    peak_flexion_rad: float,
    transmission: Transmission | None = None,
) -> tuple[Array, Array]:
    """(activation, F_e N) at the samples given: eq. 9 over F_e,mvc, flexion-relaxation, the
    concentric factor, clipped to [0, 1.2] (module docstring)."""
    theta = np.asarray(true_angle_rad, dtype=float)
    f_exo = exo_force_n(np.nan_to_num(np.asarray(true_tension_n, dtype=float)), transmission or Transmission())
    f_e = spine_loads(theta, f_exo, body).erector_n
    fe_mvc = constants.mvc_moment_nm / body.erector_arm_m
    a = f_e / fe_mvc
    if peak_flexion_rad > 0:
        onset = constants.fr_onset * peak_flexion_rad
        relax = _smoothstep((theta - onset) / max(peak_flexion_rad - onset, 1e-6))
        a = a * (1.0 - (1.0 - constants.fr_level) * relax)
    w_ext = np.maximum(-np.gradient(theta, time_s), 0.0) if theta.size > 1 else np.zeros_like(theta)
    w_peak = float(np.max(w_ext)) if w_ext.size else 0.0
    if w_peak > 0.05:  # rad/s: a trial with extension at all
        a = a * (1.0 + constants.concentric_c * w_ext / w_peak)
    return np.clip(a, 0.0, ACTIVATION_MAX), f_e


def mvc_activation(time_s: Array, cycle: Array, phase: Array) -> Array:
    """The MVC protocol's activation: each effort (phase 0 of a cycle) rises over 1 s to 1,
    holds, and relaxes over its last second; 0 between efforts."""
    t = np.asarray(time_s, dtype=float)
    a = np.zeros_like(t)
    effort = (np.asarray(cycle) >= 0) & (np.asarray(phase) == 0)
    for k in np.unique(np.asarray(cycle)[effort]):
        m = effort & (np.asarray(cycle) == k)
        t0, t1 = float(t[m].min()), float(t[m].max())
        ramp = min(MVC_RAMP_S, 0.25 * (t1 - t0)) or 1e-3
        up = 0.5 - 0.5 * np.cos(np.pi * np.clip((t[m] - t0) / ramp, 0, 1))
        down = 0.5 - 0.5 * np.cos(np.pi * np.clip((t1 - t[m]) / ramp, 0, 1))
        a[m] = up * down
    return a


#: rows of raw EMG generated at a time (4 channels: 4 MB of float64 temporaries): the memory of
#: a long trial's EMG stays bounded (design/plant.md's long trials; exo_cli.emg.sim_stream)
BLOCK_ROWS = 1 << 17


def _noise_norm(sos: Array) -> float:
    """The SD of the band-pass's output for unit white noise: sqrt(sum of h^2), h its impulse
    response (the filter's poles decay within 0.2 s at 2 kHz; 8 s of it is exact to 1e-12)."""
    impulse = np.zeros((int(8 * FS_HZ), 1))
    impulse[0, 0] = 1.0
    h = sosfilt(sos, impulse, np.zeros((sos.shape[0], 2, 1)))
    return float(np.sqrt(np.sum(h * h)))


def raw_blocks(
    activation: Array,
    constants: SubjectEmg,
    noise_seed: Sequence[int],
    options: SimEmgOptions | None = None,
    block_rows: int = BLOCK_ROWS,
) -> Iterator[NDArray[np.float32]]:
    """The raw EMG (rows x C, volts, float32) at :data:`FS_HZ`, block after block, from the
    activation (N, one column for every channel, or N x C): the band-pass carries its state
    from block to block, so the blocks join into one record whatever ``block_rows``."""
    opts = options or SimEmgOptions()
    a = np.asarray(activation, dtype=float)
    a = a[:, None] if a.ndim == 1 else a
    n, c = a.shape[0], len(constants.gain_v)
    rng = np.random.default_rng(list(noise_seed))
    # one generator per noise (carrier, amplitude, baseline), each drawn in order: the record
    # is the same whatever the block size
    g_w, g_sd, g_base = (np.random.default_rng(s) for s in np.random.SeedSequence(list(noise_seed)).spawn(3))
    sos = NOISE_SOS
    norm = _noise_norm(sos)
    # the filter's start-up transient run on noise before the record
    zi = np.zeros((sos.shape[0], 2, c))
    sosfilt(sos, g_w.standard_normal((int(FS_HZ), c)), zi)
    gain, k_sd, base = (
        np.asarray(constants.gain_v),
        np.asarray(constants.sd_noise),
        np.asarray(constants.baseline_v_rms),
    )
    mains_phase = rng.uniform(0, 2 * np.pi, c)
    beats = _beats(n / FS_HZ, constants.ecg_rate_hz, rng) if opts.ecg_v > 0 else np.zeros(0)
    for i0 in range(0, n, block_rows):
        m = min(n, i0 + block_rows) - i0
        w = sosfilt(sos, g_w.standard_normal((m, c)), zi)
        amp = a[i0 : i0 + m] * (1.0 + k_sd * g_sd.standard_normal((m, c), dtype=np.float32))
        out = gain * amp * (w / norm) + base * g_base.standard_normal((m, c), dtype=np.float32)
        t = (i0 + np.arange(m)) / FS_HZ
        if opts.mains_hz > 0:
            out += opts.mains_v * np.sin(2 * np.pi * opts.mains_hz * t[:, None] + mains_phase)
        if beats.size:
            out += opts.ecg_v * _ecg(t, beats)[:, None]
        yield np.asarray(out, dtype=np.float32)


def raw_emg(
    activation: Array,
    constants: SubjectEmg,
    noise_seed: Sequence[int],
    options: SimEmgOptions | None = None,
) -> NDArray[np.float32]:
    """The whole raw EMG of :func:`raw_blocks` in one array."""
    blocks = list(raw_blocks(activation, constants, noise_seed, options))
    return np.concatenate(blocks) if blocks else np.zeros((0, len(constants.gain_v)), dtype=np.float32)


def _beats(duration_s: float, rate_hz: float, rng: np.random.Generator) -> Array:
    """QRS times at ``rate_hz`` with 3 % beat-to-beat jitter."""
    beats = []
    tb = float(rng.uniform(0, 1 / rate_hz))
    while tb < duration_s + 1:
        beats.append(tb)
        tb += (1 / rate_hz) * (1 + 0.03 * rng.standard_normal())
    return np.asarray(beats)


def _ecg(t: Array, beats: Array) -> Array:
    """QRS-like pulses (a Ricker wavelet of 10 ms width) at the ``beats``."""
    x = np.zeros_like(t)
    s = 0.01
    lo, hi = np.searchsorted(beats, [t[0] - 5 * s, t[-1] + 5 * s]) if t.size else (0, 0)
    for b in beats[lo:hi]:
        i0, i1 = np.searchsorted(t, [b - 5 * s, b + 5 * s])
        u = (t[i0:i1] - b) / s
        x[i0:i1] += (1 - u * u) * np.exp(-0.5 * u * u)
    return x


@dataclass
class EmgPlan:
    """What a trial's EMG is drawn from: its 2 kHz clock, one activation for every channel,
    the subject's constants and the noise's seed (:func:`plan`)."""

    time_s: Array  #: (N,) trial time of the EMG samples
    activation: Array  #: (N,) the activation of every channel
    constants: SubjectEmg
    noise_seed: tuple[int, ...]


@dataclass
class SimulatedEmg:
    time_s: Array  #: (N,) trial time of the EMG samples
    raw_v: NDArray[np.float32]  #: (N, C)
    activation: Array  #: (N, C)
    constants: SubjectEmg


def plan(
    *,
    time_s: Array,
    true_angle_rad: Array,
    true_tension_n: Array,
    cycle: Array,
    phase: Array,
    kind: str,
    body: BodyParams,
    subject: str,
    seed: int,
    labels: Sequence[str],
    peak_flexion_rad: float,
    protocol_name: str = "",
    trial_key: int = 0,
) -> EmgPlan:
    """The EMG clock and activation of a trial from its per-tick truth arrays (``time_s`` etc.,
    the control rate): the activation is computed at the ticks and interpolated onto the 2 kHz
    EMG clock over the same span.
    The noise realisation is drawn from the seed, the subject, the protocol's name and
    ``trial_key`` (the trial's configuration: two conditions of one subject get independent
    noise, one command run twice the same file)."""
    t = np.asarray(time_s, dtype=float)
    rate = 1.0 / float(np.median(np.diff(t))) if t.size > 1 else 1000.0
    n = int(round(t.size * FS_HZ / rate))  # the span of the ticks, at 2 kHz
    te = np.arange(n) / FS_HZ + (float(t[0]) if t.size else 0.0)
    constants = draw_constants(subject, seed, labels)
    if kind == "mvc":
        idx = np.clip(np.searchsorted(t, te, side="right") - 1, 0, t.size - 1)
        a1 = mvc_activation(te, np.asarray(cycle)[idx], np.asarray(phase)[idx])
    else:
        # at the control rate, then onto the 2 kHz clock: the activation is smooth (eq. 9 of a
        # trunk moving below 2 Hz), and half the samples halve the model's cost
        theta = np.asarray(true_angle_rad, dtype=float)
        tension = np.nan_to_num(np.asarray(true_tension_n, dtype=float))
        a_ticks, _ = stoop_activation(t, theta, tension, body, constants, peak_flexion_rad)
        a1 = np.interp(te, t, a_ticks)
    noise_seed = (_STREAM_KEY, seed, subject_key(subject), zlib.crc32(protocol_name.encode()), trial_key, 2)
    return EmgPlan(time_s=te, activation=a1, constants=constants, noise_seed=noise_seed)


def simulate(*, options: SimEmgOptions | None = None, **kwargs: Any) -> SimulatedEmg:
    """The whole record at once (:func:`plan` then :func:`raw_emg`; keyword arguments as
    :func:`plan`'s)."""
    p = plan(**kwargs)
    raw = raw_emg(p.activation, p.constants, p.noise_seed, options)
    act = np.repeat(p.activation[:, None], len(p.constants.labels), axis=1)
    return SimulatedEmg(time_s=p.time_s, raw_v=raw, activation=act, constants=p.constants)


def constants_json(constants: SubjectEmg, options: SimEmgOptions | None = None) -> str:
    return json.dumps({**constants.as_dict(), "options": asdict(options or SimEmgOptions())}, sort_keys=True)
