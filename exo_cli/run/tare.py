"""Upright tare: with the subject standing and the drive disabled, the mean IMU pitch is the
zero of the trunk angle and the mean load-cell reading its offset (``design/peers.md``:
calibration and zeroing are what users ask for). Both are recorded in the trial file.

Re-zero (:class:`Rezero`, during the standing rests between blocks, ``timing.block_cycles``):
the load cell only. Its zero drifts with temperature (a strain-gauge bridge and its amplifier
warm up over minutes), so re-reading it with the drive disabled and the cable unloaded removes
the drift accrued since. The IMU zero is kept: the fused pitch is referenced to gravity and does
not drift, and a subject who stands a little differently after a block of lifts would move the
zero of the assistance law (F = K sin(theta)) with their posture; the rest's mean upright angle
is recorded as a check instead."""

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
        self.first_force_offset_n = np.zeros(batch)
        #: the lowest and highest angle seen in the window (is the subject still and upright?)
        self.angle_min_rad = np.full(batch, np.inf)
        self.angle_max_rad = np.full(batch, -np.inf)
        self.done = False

    def add(self, sensors: np.ndarray) -> None:
        angle = sensors[:, S_TRUNK_ANGLE]
        self.sum_angle += angle
        self.sum_force += sensors[:, S_FORCE]
        np.minimum(self.angle_min_rad, angle, out=self.angle_min_rad)
        np.maximum(self.angle_max_rad, angle, out=self.angle_max_rad)
        self.n += 1

    @property
    def angle_range_rad(self) -> np.ndarray:
        """How far the trunk moved during the window (0 before any sample)."""
        return np.where(self.n > 0, self.angle_max_rad - self.angle_min_rad, 0.0)

    def finish(self) -> None:
        if self.n:
            self.angle_zero_rad = self.sum_angle / self.n
            self.force_offset_n = self.sum_force / self.n
        #: the upright tare's own offset (re-zeros move force_offset_n on from it)
        self.first_force_offset_n = self.force_offset_n.copy()
        self.done = True

    def apply(self, sensors: np.ndarray) -> None:
        if self.done:
            _apply(sensors, self.angle_zero_rad, self.force_offset_n)


@nb.njit(cache=True)
def _apply(sensors: np.ndarray, angle_zero: np.ndarray, force_offset: np.ndarray) -> None:
    for b in range(sensors.shape[0]):
        apply_one(sensors[b], angle_zero[b], force_offset[b])


@nb.njit(cache=True)
def apply_one(sensors: np.ndarray, angle_zero: float, force_offset: float) -> None:
    """The tare on one plant's sensor row."""
    sensors[S_TRUNK_ANGLE] -= angle_zero
    sensors[S_FORCE] -= force_offset


class Rezero:
    """The load-cell re-zero of one rest: accumulates the *corrected* samples of its window, then
    moves the tare's force offset by their mean (what the cell reads above the current zero with
    the drive disabled)."""

    def __init__(self, batch: int) -> None:
        self.sum_angle = np.zeros(batch)
        self.sum_force = np.zeros(batch)
        self.n = 0

    def add(self, corrected: np.ndarray) -> None:
        self.sum_angle += corrected[:, S_TRUNK_ANGLE]
        self.sum_force += corrected[:, S_FORCE]
        self.n += 1

    def finish(self, tare: Tare) -> tuple[np.ndarray, np.ndarray]:
        """Apply to ``tare``; return (change of the force offset N, mean upright angle rad)."""
        n = max(self.n, 1)
        change = self.sum_force / n
        angle = self.sum_angle / n
        if self.n:
            tare.force_offset_n = tare.force_offset_n + change
        self.sum_angle[:] = 0.0
        self.sum_force[:] = 0.0
        self.n = 0
        return change, angle
