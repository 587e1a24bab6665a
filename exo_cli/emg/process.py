"""The surface-EMG processing pipeline of design/emg.md ("Processing"), step by step.

1. remove the mean of the whole record;
2. band-pass ``butter(4, [30, min(450, 0.45 fs)], "bandpass", fs=fs, output="sos")`` with
   ``sosfiltfilt`` (the 30 Hz corner removes ECG from trunk channels: Drake & Callaghan 2006);
3. full-wave rectification;
4. linear envelope: ``butter(4, 6, "lowpass", fs=fs, output="sos")`` with ``sosfiltfilt``;
5. MVC normalisation: a channel's reference is the highest 0.5 s moving mean of its envelope over
   all of the subject's MVC efforts; %MVC = 100 x envelope / reference.

scipy's filters as emg.md writes them; no EMG library does this pipeline as specified
(neurokit2 hard-codes 1 kHz inside its amplitude function). Pure functions on arrays
(samples x channels, volts); NaN samples (gaps) are not expected here: the caller drops or
fills them and flags the channel (:mod:`exo_cli.emg.quality`).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from exo_cli.errors import ConfigError

Array = NDArray[np.float64]

BAND_LOW_HZ = 30.0  #: design/emg.md step 2 (Drake & Callaghan 2006: removes ECG)
BAND_HIGH_HZ = 450.0  #: design/emg.md step 2, at most 0.45 fs
ENVELOPE_HZ = 6.0  #: design/emg.md step 4
ORDER = 4  #: design/emg.md steps 2 and 4
MVC_WINDOW_S = 0.5  #: design/emg.md step 5: the highest 0.5 s moving mean
#: the shortest record the zero-phase filters take: sosfiltfilt pads 3 x (2 x sections + 1)
MIN_SAMPLES = 3 * (2 * ORDER + 1) + 1


@lru_cache(maxsize=16)
def bandpass_sos(fs_hz: float) -> Array:
    """Step 2's filter: ``butter(4, [30, min(450, 0.45 fs)], "bandpass", fs=fs, output="sos")``."""
    high = min(BAND_HIGH_HZ, 0.45 * fs_hz)
    if high <= BAND_LOW_HZ:
        raise ConfigError(f"an EMG sampled at {fs_hz:g} Hz is too slow for the 30 Hz band-pass (needs > 66.7 Hz).")
    return np.asarray(signal.butter(ORDER, [BAND_LOW_HZ, high], "bandpass", fs=fs_hz, output="sos"))


@lru_cache(maxsize=16)
def envelope_sos(fs_hz: float) -> Array:
    """Step 4's filter: ``butter(4, 6, "lowpass", fs=fs, output="sos")``."""
    return np.asarray(signal.butter(ORDER, ENVELOPE_HZ, "lowpass", fs=fs_hz, output="sos"))


def _as_2d(x: NDArray[np.floating] | Sequence[float]) -> tuple[Array, bool]:
    a = np.asarray(x, dtype=float)
    if a.ndim == 1:
        return a[:, None], True
    if a.ndim != 2:
        raise ConfigError("EMG data must be samples x channels.")
    return a, False


def envelope(raw: NDArray[np.floating], fs_hz: float) -> Array:
    """Steps 1-4: the linear envelope of ``raw`` (samples x channels, or one channel), in the
    raw data's unit. The filters run along time, zero phase, on float64."""
    x, one = _as_2d(raw)
    if x.shape[0] < MIN_SAMPLES:
        raise ConfigError(f"an EMG record needs at least {MIN_SAMPLES} samples for the zero-phase filters.")
    x = x - x.mean(axis=0)  # 1. the mean of the whole record
    x = signal.sosfiltfilt(bandpass_sos(float(fs_hz)), x, axis=0)  # 2.
    np.abs(x, out=x)  # 3. full-wave rectification
    env = np.asarray(signal.sosfiltfilt(envelope_sos(float(fs_hz)), x, axis=0))  # 4.
    return env[:, 0] if one else env


def moving_mean_max(env: NDArray[np.floating], fs_hz: float, window_s: float = MVC_WINDOW_S) -> Array:
    """The highest ``window_s`` moving mean of each channel (step 5), over one effort or more.
    A record shorter than the window gives its plain mean."""
    e, _ = _as_2d(env)
    n = max(1, int(round(window_s * fs_hz)))
    if e.shape[0] <= n:
        return np.asarray(e.mean(axis=0))
    c = np.cumsum(np.vstack([np.zeros((1, e.shape[1])), e]), axis=0)
    means = (c[n:] - c[:-n]) / n
    return np.asarray(means.max(axis=0))


def mvc_reference(efforts: Sequence[NDArray[np.floating]], fs_hz: float, window_s: float = MVC_WINDOW_S) -> Array:
    """Step 5: per channel, the highest ``window_s`` moving mean of the envelope over *all* the
    efforts (each a samples x channels envelope of one effort)."""
    if not efforts:
        raise ConfigError("an MVC reference needs at least one effort.")
    per = np.vstack([moving_mean_max(e, fs_hz, window_s) for e in efforts])
    return np.asarray(per.max(axis=0))


def percent_mvc(env: NDArray[np.floating], reference: NDArray[np.floating]) -> Array:
    """%MVC = 100 x envelope / reference, channel by channel."""
    ref = np.asarray(reference, dtype=float)
    if np.any(~np.isfinite(ref)) or np.any(ref <= 0):
        raise ConfigError("an MVC reference must be positive and finite on every channel.")
    return np.asarray(100.0 * np.asarray(env, dtype=float) / ref)
