"""Physics of the simulated plant: capstan ratio, slack, actuator limits, integration accuracy,
determinism and batch independence."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exo_cli.plant.base import C_CURRENT_REF, C_MODE, N_SENSORS, S_FORCE, new_commands
from exo_cli.plant.sim import calibration
from exo_cli.plant.sim import kernel as K
from exo_cli.plant.sim.params import CableParams, SimParams
from exo_cli.plant.sim.plant import SimElement, SimPlant
from exo_cli.protocol.schema import MotionConfig, TimingConfig

TRUTH_TE, TRUTH_TM, TRUTH_XP = 1, 2, 3


def still_plant(params: SimParams | None = None, batch: int = 1) -> SimPlant:
    """A plant (batch of ``batch``) whose wearer stands still."""
    if batch == 1:
        return calibration.still_plant(params)
    els = [SimElement(params or SimParams(), MotionConfig(), seed=1, subject_index=i) for i in range(batch)]
    plant = SimPlant(els, TimingConfig(cycles=1))
    plant.starts[:] = 1e9
    return plant


def run(plant: SimPlant, ticks: int, mode: int, vref: float = 0.0, iref: float = 0.0) -> np.ndarray:
    return calibration.hold(plant, ticks, mode, velocity_rad_s=vref, current_a=iref)


def test_steady_reel_in_and_pay_out_give_the_capstan_ratio() -> None:
    cable = CableParams(mu=0.1, sheath_bend_rad=math.pi, sheath_bend_cycle_variation=0.0)
    plant = still_plant(SimParams(cable=cable))
    mu_theta = 0.1 * math.pi
    reel_in = run(plant, 8000, 1, vref=2.0)  # 2.8 mm/s of cable toward the motor
    ratio_in = reel_in[-1, TRUTH_TM] / reel_in[-1, TRUTH_TE]
    assert reel_in[-1, TRUTH_TE] > 50.0
    assert ratio_in == pytest.approx(math.exp(mu_theta), rel=2e-3)
    pay_out = run(plant, 6000, 1, vref=-1.5)  # the friction state settles over ~5 delta of sliding
    assert pay_out[-1, TRUTH_TE] > 10.0
    ratio_out = pay_out[-1, TRUTH_TM] / pay_out[-1, TRUTH_TE]
    assert ratio_out == pytest.approx(math.exp(-mu_theta), rel=2e-3)


def test_slack_cable_never_pushes() -> None:
    plant = still_plant()
    run(plant, 3000, 1, vref=3.0)  # build tension
    rows = run(plant, 2000, 1, vref=-60.0)  # pay out far more than the stretch
    assert rows[:, TRUTH_TE].min() >= 0.0
    assert rows[:, TRUTH_TM].min() >= 0.0
    assert rows[-1, TRUTH_TE] == 0.0 and rows[-1, TRUTH_TM] == 0.0


def test_pull_at_nominal_motor_torque() -> None:
    # design/plant.md target 1: about 1440-1560 N (2 Nm x 36 / 0.05 m = 1440 N ideal)
    assert 1440.0 <= calibration.pull_at_nominal_torque_n() <= 1560.0
    plant = still_plant()
    i_nominal = 2.0 / 0.2886
    rows = run(plant, 6000, 2, iref=i_nominal)
    assert np.ptp(rows[-500:, TRUTH_TM]) < 1.0  # settled


def test_cable_speed_at_nominal_motor_speed() -> None:
    speed = calibration.speed_at_nominal_speed_m_s()
    assert speed == pytest.approx(0.218, abs=0.005)  # [P] Sec. VI: 0.22 m/s
    assert speed == pytest.approx(SimParams().motor.nominal_speed_rad_s * 0.05 / 36.0, rel=1e-3)


def test_disabled_drive_gives_no_torque() -> None:
    plant = still_plant()
    rows = run(plant, 200, 0, vref=50.0, iref=5.0)
    assert np.all(rows[:, 6] == 0.0)  # motor torque K_t i


def test_can_delay_postpones_commands() -> None:
    plant = still_plant()
    delay = plant.p[0, K.P_CAN_DELAY]
    cmd = new_commands(1)
    cmd[:, C_MODE], cmd[:, C_CURRENT_REF] = 2, 1.0
    plant.command(cmd)
    plant.advance()  # 1 ms: the 1.5 ms delay has not elapsed
    assert delay > 1e-3
    assert plant.x[0, K.X_MODE] == 0.0
    plant.command(cmd)
    plant.advance()
    assert plant.x[0, K.X_MODE] == 2.0


def test_sensors_are_finite_and_in_si() -> None:
    plant = still_plant()
    s = np.zeros((1, N_SENSORS))
    plant.read(s)
    assert np.isfinite(s).all()
    assert abs(s[0, S_FORCE]) < 10.0  # offset and noise of an unloaded load cell, N


def test_batch_member_equals_single_run() -> None:
    one = still_plant(batch=1)
    three = still_plant(batch=3)
    a = run(one, 1500, 1, vref=4.0)
    b = run(three, 1500, 1, vref=4.0)
    np.testing.assert_array_equal(a, b)
