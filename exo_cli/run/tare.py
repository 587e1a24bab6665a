"""Upright tare: with the subject standing and the drive disabled, the mean IMU pitch is the
zero of the trunk angle and the mean load-cell reading its offset (``design/peers.md``:
calibration and zeroing are what users ask for). Both are recorded in the trial file."""

from __future__ import annotations

import numba as nb
import numpy as np

from exo_cli.plant.base import S_FORCE, S_TRUNK_ANGLE


class Tare:
    """Accumulates samples during the tare window, then corrects every later sample."""

    def __init__(self, batch: int) -> None:
        self.sum_angle = np.zeros(batch)
        self.sum_force = np.zeros(batch)
        self.n = 0
        self.angle_zero_rad = np.zeros(batch)
        self.force_offset_n = np.zeros(batch)
        self.done = False

    def add(self, sensors: np.ndarray) -> None:
        self.sum_angle += sensors[:, S_TRUNK_ANGLE]
        self.sum_force += sensors[:, S_FORCE]
        self.n += 1

    def finish(self) -> None:
        if self.n:
            self.angle_zero_rad = self.sum_angle / self.n
            self.force_offset_n = self.sum_force / self.n
        self.done = True

    def apply(self, sensors: np.ndarray) -> None:
        if self.done:
            _apply(sensors, self.angle_zero_rad, self.force_offset_n)


@nb.njit(cache=True)
def _apply(sensors: np.ndarray, angle_zero: np.ndarray, force_offset: np.ndarray) -> None:
    for b in range(sensors.shape[0]):
        sensors[b, S_TRUNK_ANGLE] -= angle_zero[b]
        sensors[b, S_FORCE] -= force_offset[b]
