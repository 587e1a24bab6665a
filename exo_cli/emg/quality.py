"""Channel quality of a recorded EMG stream (design/emg.md "Processing": reported per channel,
never hidden). Thresholds as emg.md writes them:

- ``flat``: the envelope's SD below 1 uV (a lifted or shorted electrode);
- ``saturated``: more than 0.1 % of the samples within 1 % (of the recorded range) of the
  recorded extremes (the amplifier clipping);
- ``mains``: the power at 50 or 60 Hz +- 1 Hz is above 0.2 of the power over 20-450 Hz
  (Welch's periodogram, 1 s segments: 1 Hz bins);
- ``gaps``: jumps in the stream's LSL stamps longer than 2 nominal periods (the stream's
  ``gaps`` attribute) and samples that are not finite;
- ``clock_offset_jump``: two successive LSL clock offsets differ by more than
  :data:`OFFSET_JUMP_S` ([E]: offsets of a LAN stream drift by microseconds per second; a jump
  of a millisecond is a reset of the other clock or a lost synchronisation).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal

FLAT_SD_V = 1e-6
SATURATED_FRACTION = 0.001
SATURATED_BAND = 0.01
MAINS_RATIO = 0.2
MAINS_HZ = (50.0, 60.0)
OFFSET_JUMP_S = 1e-3


def mains_ratio(raw: NDArray[np.floating], fs_hz: float) -> NDArray[np.float64]:
    """Per channel: the larger of the 50 and 60 Hz (+- 1 Hz) power over the 20-450 Hz power."""
    x = np.asarray(raw, dtype=float)
    nper = int(min(x.shape[0], round(fs_hz)))
    f, p = signal.welch(x, fs=fs_hz, nperseg=nper, axis=0)
    band = (f >= 20.0) & (f <= min(450.0, 0.5 * fs_hz))
    total = p[band].sum(axis=0)
    ratios = []
    for hz in MAINS_HZ:
        if hz + 1 > 0.5 * fs_hz:
            continue
        m = (f >= hz - 1.0) & (f <= hz + 1.0)
        ratios.append(p[m].sum(axis=0) / np.where(total > 0, total, np.inf))
    return np.max(np.vstack(ratios), axis=0) if ratios else np.zeros(x.shape[1])


def saturated_fraction(raw: NDArray[np.floating]) -> NDArray[np.float64]:
    x = np.asarray(raw, dtype=float)
    hi, lo = x.max(axis=0), x.min(axis=0)
    band = SATURATED_BAND * (hi - lo)
    near = (x >= hi - band) | (x <= lo + band)
    out = near.mean(axis=0)
    return np.where(hi > lo, out, 1.0)


def channel_quality(
    raw: NDArray[np.floating],
    env: NDArray[np.floating],
    fs_hz: float,
    labels: tuple[str, ...],
    gaps: int,
    nonfinite: NDArray[np.integer],
    clock_offsets: NDArray[np.floating],
) -> dict[str, dict[str, Any]]:
    """The flags of every channel (``raw`` and ``env`` in volts, samples x channels)."""
    sd = np.asarray(env, dtype=float).std(axis=0)
    sat = saturated_fraction(raw)
    mains = mains_ratio(raw, fs_hz)
    off = np.asarray(clock_offsets, dtype=float)
    jump = float(np.max(np.abs(np.diff(off[:, 1])))) if off.ndim == 2 and off.shape[0] > 1 else 0.0
    out: dict[str, dict[str, Any]] = {}
    for c, label in enumerate(labels):
        flags = {
            "flat": bool(sd[c] < FLAT_SD_V),
            "saturated": bool(sat[c] > SATURATED_FRACTION),
            "mains": bool(mains[c] > MAINS_RATIO),
            "gaps": int(gaps) + int(nonfinite[c]),
            "clock_offset_jump": bool(jump > OFFSET_JUMP_S),
        }
        out[label] = {
            **flags,
            "ok": not (
                flags["flat"] or flags["saturated"] or flags["mains"] or flags["gaps"] or flags["clock_offset_jump"]
            ),
            "envelope_sd_uv": float(sd[c] * 1e6),
            "saturated_fraction": float(sat[c]),
            "mains_ratio": float(mains[c]),
            "max_clock_offset_step_s": jump,
        }
    return out
