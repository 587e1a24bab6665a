"""Counter-based random numbers for the simulated sensors.

A noise value is a pure function of (key, stream, index): the same plant element gives the same
noise whatever batch it runs in and however the run is chunked, and a held IMU frame reads the
same value at every tick. The mixer is SplitMix64's finaliser (Steele, Lea, Flood, OOPSLA 2014);
normals come from Box-Muller on two independent uniforms.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_TWO53 = 1.0 / 9007199254740992.0


@nb.njit(cache=True, inline="always")
def _mix(z: np.uint64) -> np.uint64:
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@nb.njit(cache=True)
def uniform(key: np.uint64, stream: int, index: int) -> float:
    """A uniform number in (0, 1) for (key, stream, index)."""
    c = np.uint64(stream) * _GOLDEN + np.uint64(index)
    h = _mix(key ^ _mix(c + _GOLDEN))
    return (float(h >> _S11) + 0.5) * _TWO53


@nb.njit(cache=True)
def normal(key: np.uint64, stream: int, index: int) -> float:
    """A standard normal number for (key, stream, index) (Box-Muller)."""
    u1 = uniform(key, 2 * stream, index)
    u2 = uniform(key, 2 * stream + 1, index)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)
