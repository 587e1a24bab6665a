"""The trunk angle identification lets the simulated wearer follow: the gyro's rate integrated
over each cycle and re-anchored to the IMU's fused angle where the trunk stands upright.

Why: an IMU's fused pitch carries a slowly varying dynamic error while the trunk moves
(design/plant.md, Sensors: 1-3 deg, below about 0.2 Hz; none standing still). Its band holds the
stoop's own 0.125 Hz, so no filter separates it from the motion, and identification that replays
the measured angle fits the plant to it (seed 11 of the recovery draw: a held-out velocity fit of
89.7 %, 90.4 % with this angle; benchmarks/twin_gap.py). The gyro's rate
(``/signals/trunk_velocity``, trial-format.md: measured d(theta)/dt) has no such error; its
integral drifts only with the gyro's bias and noise, and between two upright instants a few
seconds apart a straight line takes the bias out (the zero-velocity update of inertial gait
analysis, here at the cycle boundaries, where the stoop protocol starts each cycle upright).

Identification's fits, its held-out fit and every replay use it where the file has a usable rate
(``design/digital-twin.md``, Replay; ``twin.replay.wearer_motion``), else the measured angle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from exo_cli.twin.replay import Recording

#: half-width of the window the anchor averages over at each cycle boundary: the fused angle's
#: noise (plant.md: 0.05-0.2 deg RMS) averaged over 2 x 20 samples of a 500 Hz IMU held at 1 kHz
ANCHOR_HALF_WIDTH_S = 0.02
#: beyond this RMS difference from the fused angle the gyro is taken as broken (a rate in the
#: wrong unit, a dead axis): three times design/plant.md's largest dynamic error (3 deg)
MAX_DIFFERENCE_RAD = math.radians(9.0)


@dataclass(frozen=True)
class AnchoredAngle:
    """The wearer's angle for identification and what it is: ``angle_rad`` (same samples and
    zero as the fused angle it came from), the number of anchors, and its RMS difference from
    the fused angle inside the cycles (the dynamic error it took out, as far as the data tell).
    ``used`` is False when the fused angle was kept (fewer than two anchors, a broken gyro)."""

    angle_rad: np.ndarray
    anchors: int
    rms_difference_rad: float
    used: bool
    reason: str = ""


def cycle_boundaries(cycle: np.ndarray) -> np.ndarray:
    """The sample indices where each cycle starts, and one past the end of the last: the
    upright instants of a stoop protocol (``/signals/cycle``: -1 outside the cycles)."""
    c = np.asarray(cycle)
    inside = c >= 0
    starts = np.flatnonzero(inside & np.concatenate(([True], c[1:] != c[:-1])))
    if starts.size == 0:
        return starts
    last = int(np.flatnonzero(inside)[-1]) + 1
    return np.unique(np.append(starts, min(last, c.size - 1)))


def anchored_angle(angle_rad: np.ndarray, rate_rad_s: np.ndarray, cycle: np.ndarray, rate_hz: float) -> AnchoredAngle:
    """The gyro's ``rate_rad_s`` integrated (trapezoid, ``scipy.integrate``) and shifted, between
    each pair of cycle boundaries, by the straight line that makes it meet the fused
    ``angle_rad`` at both (each anchor averaged over ±``ANCHOR_HALF_WIDTH_S``). Outside the first
    and last boundary, and wherever the result cannot be trusted (see :class:`AnchoredAngle`),
    the fused angle is kept. Pure: the inputs are not changed."""
    from scipy.integrate import cumulative_trapezoid

    angle = np.asarray(angle_rad, dtype=np.float64)
    rate = np.asarray(rate_rad_s, dtype=np.float64)
    if angle.shape != rate.shape or angle.ndim != 1:
        raise ValueError("angle and rate must be 1-D arrays of the same length")
    kept = angle.copy()
    bounds = cycle_boundaries(cycle)
    if bounds.size < 2:
        return AnchoredAngle(kept, int(bounds.size), 0.0, False, "fewer than two cycle boundaries to anchor to")
    if not (np.all(np.isfinite(rate)) and np.all(np.isfinite(angle))):
        return AnchoredAngle(kept, int(bounds.size), 0.0, False, "the angle or the rate is not finite everywhere")
    phi = cumulative_trapezoid(rate, dx=1.0 / rate_hz, initial=0.0)
    w = max(1, int(round(ANCHOR_HALF_WIDTH_S * rate_hz)))
    offsets = np.array([np.mean((angle - phi)[max(b - w, 0) : b + w + 1]) for b in bounds])
    lo, hi = int(bounds[0]), int(bounds[-1])
    k = np.arange(lo, hi + 1)
    out = kept.copy()
    out[lo : hi + 1] = phi[lo : hi + 1] + np.interp(k, bounds, offsets)
    diff = float(np.sqrt(np.mean((out[lo : hi + 1] - angle[lo : hi + 1]) ** 2)))
    if not diff <= MAX_DIFFERENCE_RAD:
        return AnchoredAngle(
            kept,
            int(bounds.size),
            diff,
            False,
            f"the integrated gyro differs from the fused angle by {math.degrees(diff):.1f} deg RMS "
            f"(more than {math.degrees(MAX_DIFFERENCE_RAD):.0f}): trunk_velocity is not the angle's rate",
        )
    return AnchoredAngle(out, int(bounds.size), diff, True)


def of_recording(rec: Recording) -> AnchoredAngle:
    """:func:`anchored_angle` of a recording: its tare-corrected fused angle and its gyro rate,
    over its complete cycles (an aborted trial's last cycle ends mid-stoop, not upright: it keeps
    the fused angle)."""
    from exo_cli.twin.replay import corrected_angle

    cycle = np.asarray(rec.signals["cycle"])
    whole = np.where(np.isin(cycle, rec.complete_cycles()), cycle, -1)
    return anchored_angle(corrected_angle(rec), rec.signals["trunk_velocity"], whole, rec.rate_hz)
