"""Actuator calibration targets measured on the simulated plant (``design/plant.md``, target 1):
the cable pull at the nominal motor torque and the cable speed at the nominal motor speed,
each from a short simulation with the wearer standing still, not from the formula."""

from __future__ import annotations

import numpy as np

from exo_cli.plant.base import C_CURRENT_REF, C_MODE, C_VELOCITY_REF, MODE_CURRENT, MODE_VELOCITY, new_commands
from exo_cli.plant.sim import kernel as K
from exo_cli.plant.sim.params import SimParams
from exo_cli.plant.sim.plant import SimElement, SimPlant
from exo_cli.protocol.schema import MotionConfig, TimingConfig

TRUTH_TENSION_MOTOR = 2
TRUTH_CABLE_MOTOR = 3


def still_plant(params: SimParams | None = None) -> SimPlant:
    """One plant whose wearer stands still for the whole test."""
    plant = SimPlant(
        [SimElement(params or SimParams(), MotionConfig(), seed=1, subject_index=0)], TimingConfig(cycles=1)
    )
    plant.starts[:] = 1e9  # the motion never starts
    return plant


def hold(plant: SimPlant, ticks: int, mode: int, velocity_rad_s: float = 0.0, current_a: float = 0.0) -> np.ndarray:
    """Hold one drive command for ``ticks``; the truth rows, shape (ticks, len(TRUTH))."""
    cmd = new_commands(plant.batch)
    cmd[:, C_MODE], cmd[:, C_VELOCITY_REF], cmd[:, C_CURRENT_REF] = mode, velocity_rad_s, current_a
    truth = np.zeros((plant.batch, 7))
    rows = np.zeros((ticks, 7))
    for k in range(ticks):
        plant.command(cmd)
        plant.advance()
        plant.read_truth(truth)
        rows[k] = truth[0]
    return rows


def pull_at_nominal_torque_n(params: SimParams | None = None, seconds: float = 6.0) -> float:
    """Cable tension at the motor end once settled, with the nominal torque's current held
    against the standing wearer."""
    params = params or SimParams()
    i = params.motor.nominal_torque_nm / params.motor.torque_constant_nm_per_a
    rows = hold(still_plant(params), int(seconds * 1000), MODE_CURRENT, current_a=i)
    return float(rows[-1, TRUTH_TENSION_MOTOR])


def speed_at_nominal_speed_m_s(params: SimParams | None = None) -> float:
    """Cable speed at the pulley while the drive pays a slack cable out at the nominal speed."""
    params = params or SimParams()
    plant = still_plant(params)
    rows = hold(plant, 600, MODE_VELOCITY, velocity_rad_s=-params.motor.nominal_speed_rad_s)
    dt = plant.p[0, K.P_TICK_DT]
    return float(-(rows[-1, TRUTH_CABLE_MOTOR] - rows[-101, TRUTH_CABLE_MOTOR]) / (100 * dt))
