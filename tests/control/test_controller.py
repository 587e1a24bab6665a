"""The controller against hand-computed values: virtual impedance (eq. 12-14), clamp and ramp,
the discrete PID (filtered derivative, anti-windup, slack guard) and the open-loop mode."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from exo_cli.control.controller import Controller
from exo_cli.plant.base import (
    C_CURRENT_REF,
    C_MODE,
    C_VELOCITY_REF,
    S_FORCE,
    S_TRUNK_ACCELERATION,
    S_TRUNK_ANGLE,
    S_TRUNK_VELOCITY,
    new_commands,
    new_sensors,
)
from exo_cli.protocol.schema import ControllerConfig, ImpedanceConfig, PidConfig, SafetyConfig

DT = 1e-3


def make(cfg: ControllerConfig | None = None, safety: SafetyConfig | None = None) -> Controller:
    return Controller([cfg or ControllerConfig()], [safety or SafetyConfig()], 1000.0)


def sample(theta: float = 0.0, thd: float = 0.0, thdd: float = 0.0, force: float = 0.0) -> np.ndarray:
    s = new_sensors(1)
    s[0, S_TRUNK_ANGLE], s[0, S_TRUNK_VELOCITY], s[0, S_TRUNK_ACCELERATION], s[0, S_FORCE] = theta, thd, thdd, force
    return s


def test_eq14_force_reference_hand_computed() -> None:
    ctl = make(ControllerConfig(pid=PidConfig()))
    cmd = new_commands(1)
    ctl.step(sample(theta=math.radians(30), thd=0.5), 1.0, cmd)
    # 200 sin(30 deg) + 20 * 0.5 = 100 + 10
    assert ctl.force_ref[0] == pytest.approx(110.0, abs=1e-12)


def test_torque_form_eq12_13_equals_force_form() -> None:
    torque = ImpedanceConfig(stiffness_nm=6.0, damping_nm_s_per_rad=0.6, inertia_nm_s2_per_rad=0.03, r1_m=0.03)
    force = ImpedanceConfig(stiffness_n=200.0, damping_n_s_per_rad=20.0, inertia_n_s2_per_rad=1.0)
    a, b = make(ControllerConfig(impedance=torque)), make(ControllerConfig(impedance=force))
    s = sample(theta=1.2, thd=-0.4, thdd=0.7)
    a.step(s, 1.0, new_commands(1))
    b.step(s, 1.0, new_commands(1))
    expected = 1.0 * 0.7 + 20.0 * -0.4 + 200.0 * math.sin(1.2)
    assert a.force_ref[0] == pytest.approx(expected, rel=1e-12)
    assert b.force_ref[0] == pytest.approx(expected, rel=1e-12)


def test_linear_profile_and_reference_angle() -> None:
    imp = ImpedanceConfig(stiffness_n=100.0, damping_n_s_per_rad=0.0, stiffness_profile="linear", theta_ref_rad=0.2)
    ctl = make(ControllerConfig(impedance=imp))
    ctl.step(sample(theta=1.0), 1.0, new_commands(1))
    assert ctl.force_ref[0] == pytest.approx(100.0 * 0.8)


@pytest.mark.parametrize(
    ("theta", "thd", "expected"),
    [(-0.3, 0.0, 0.0), (0.1, -5.0, 0.0), (math.pi / 2, 10.0, 250.0), (float("nan"), 0.0, 0.0)],
)
def test_reference_clamped_to_zero_and_limit(theta: float, thd: float, expected: float) -> None:
    ctl = make(ControllerConfig(pid=PidConfig(min_tension_n=0.0)), safety=SafetyConfig(force_ref_limit_n=250.0))
    ctl.step(sample(theta=theta, thd=thd), 1.0, new_commands(1))
    assert ctl.force_ref[0] == expected


@pytest.mark.parametrize(("theta", "thd"), [(-0.3, 0.0), (0.0, 0.0), (0.02, 0.0), (float("nan"), 0.0)])
def test_closed_loop_holds_the_minimum_tension(theta: float, thd: float) -> None:
    """Closed loop: the reference never falls below min_tension_n (a cable held taut above the
    worst load-cell offset); above it the impedance law is untouched; the ramp scales both."""
    ctl = make(ControllerConfig(pid=PidConfig(min_tension_n=8.0)))
    ctl.step(sample(theta=theta, thd=thd), 1.0, new_commands(1))
    assert ctl.force_ref[0] == 8.0
    ctl.step(sample(theta=theta, thd=thd), 0.25, new_commands(1))
    assert ctl.force_ref[0] == 2.0
    ctl.step(sample(theta=math.radians(30)), 1.0, new_commands(1))
    assert ctl.force_ref[0] == pytest.approx(100.0)


def test_open_loop_has_no_tension_floor() -> None:
    ctl = make(ControllerConfig(mode="open-loop", pid=PidConfig(min_tension_n=8.0)))
    cmd = new_commands(1)
    ctl.step(sample(theta=-0.1), 1.0, cmd)
    assert ctl.force_ref[0] == 0.0 and cmd[0, C_CURRENT_REF] == 0.0


@pytest.mark.parametrize("offset_n", [-5.0, 5.0])
def test_an_offset_never_pays_the_cable_out_into_slack(offset_n: float) -> None:
    """Upright, true tension T, the load cell reading T + offset: the loop settles where the
    reading meets the 8 N floor, T = 8 - offset, taut for any offset below 8 N either way.
    A first-order cable (force rate = stiffness x cable speed) closes the loop by hand."""
    ctl = make(ControllerConfig(pid=PidConfig(kp_rad_s_per_n=1.1, ki_rad_s2_per_n=7.4, min_tension_n=8.0)))
    cmd = new_commands(1)
    true_n = 0.0
    k_n_per_rad = 3000.0 * 0.05 / 36  # 3 N/mm of series stiffness through the nameplate pulley and gear
    lowest = math.inf
    for k in range(20_000):
        ctl.step(sample(theta=0.0, force=true_n + offset_n), 1.0, cmd)
        true_n = max(true_n + k_n_per_rad * cmd[0, C_VELOCITY_REF] * DT, 0.0)
        if k > 5000:
            lowest = min(lowest, true_n)
    assert true_n == pytest.approx(8.0 - offset_n, abs=0.05)
    assert lowest > 2.5


def test_ramp_scales_reference() -> None:
    ctl = make()
    for ramp, expected in [(-1.0, 0.0), (0.0, 0.0), (0.25, 25.0), (1.0, 100.0), (3.0, 100.0)]:
        ctl.step(sample(theta=math.radians(30)), ramp, new_commands(1))
        assert ctl.force_ref[0] == pytest.approx(expected)


def test_pid_proportional_and_integral_hand_computed() -> None:
    pid = PidConfig(kp_rad_s_per_n=2.0, ki_rad_s2_per_n=10.0, kd_rad_per_n=0.0)
    ctl = make(ControllerConfig(pid=pid))
    cmd = new_commands(1)
    s = sample(theta=math.radians(30), force=90.0)  # reference 100 N, error +10 N
    ctl.step(s, 1.0, cmd)
    # u = kp e + I, with I integrated after the output is formed: first tick u = 20
    assert cmd[0, C_MODE] == 1.0
    assert cmd[0, C_VELOCITY_REF] == pytest.approx(20.0)
    ctl.step(s, 1.0, cmd)
    assert cmd[0, C_VELOCITY_REF] == pytest.approx(20.0 + 10.0 * 10.0 * DT)
    for _ in range(98):
        ctl.step(s, 1.0, cmd)
    assert cmd[0, C_VELOCITY_REF] == pytest.approx(20.0 + 99 * 0.1)


def test_pid_filtered_derivative_hand_computed() -> None:
    pid = PidConfig(kp_rad_s_per_n=0.0, ki_rad_s2_per_n=0.0, kd_rad_per_n=0.01, derivative_filter_hz=50.0)
    ctl = make(ControllerConfig(pid=pid))
    cmd = new_commands(1)
    ctl.step(sample(theta=math.radians(30), force=100.0), 1.0, cmd)  # error 0
    assert cmd[0, C_VELOCITY_REF] == pytest.approx(0.0)
    ctl.step(sample(theta=math.radians(30), force=95.0), 1.0, cmd)  # error steps to +5 N
    tau = 1 / (2 * math.pi * 50.0)
    a = DT / (tau + DT)
    d1 = a * 0.01 * 5.0 / DT
    assert cmd[0, C_VELOCITY_REF] == pytest.approx(d1)
    ctl.step(sample(theta=math.radians(30), force=95.0), 1.0, cmd)  # error constant: decays
    assert cmd[0, C_VELOCITY_REF] == pytest.approx(d1 * (1 - a))


def test_anti_windup_stops_integration_at_the_limit() -> None:
    pid = PidConfig(kp_rad_s_per_n=1.0, ki_rad_s2_per_n=100.0, output_limit_rad_s=50.0)
    ctl = make(ControllerConfig(pid=pid))
    cmd = new_commands(1)
    for _ in range(2000):  # a large persistent error: 100 N
        ctl.step(sample(theta=math.radians(30), force=0.0), 1.0, cmd)
    assert cmd[0, C_VELOCITY_REF] == pytest.approx(50.0)
    integral_saturated = ctl.r[0, 0]
    # error reverses: the output leaves the limit at once instead of unwinding a huge integral
    ctl.step(sample(theta=math.radians(30), force=200.0), 1.0, cmd)
    assert cmd[0, C_VELOCITY_REF] < 0.0
    assert integral_saturated <= 50.0


def test_slack_guard_never_pays_out_a_slack_cable() -> None:
    pid = PidConfig(kp_rad_s_per_n=2.0, ki_rad_s2_per_n=10.0, slack_force_n=2.0, min_tension_n=0.0)
    ctl = make(ControllerConfig(pid=pid))
    cmd = new_commands(1)
    for _ in range(500):  # reference 0 (upright), load cell reads +1 N: error -1 N
        ctl.step(sample(theta=-0.05, force=1.0), 1.0, cmd)
        assert cmd[0, C_VELOCITY_REF] >= 0.0
    assert ctl.r[0, 0] == 0.0
    ctl.step(sample(theta=-0.05, force=10.0), 1.0, cmd)  # taut cable, force too high: pay out
    assert cmd[0, C_VELOCITY_REF] == pytest.approx(-20.0)


def test_open_loop_current_through_the_ideal_transmission() -> None:
    ctl = make(ControllerConfig(mode="open-loop"))
    cmd = new_commands(1)
    ctl.step(sample(theta=math.radians(30), force=12345.0), 1.0, cmd)  # load cell ignored
    assert cmd[0, C_MODE] == 2.0
    assert cmd[0, C_VELOCITY_REF] == 0.0
    # i = F r_p / (N K_t) = 100 * 0.05 / (36 * 0.2886)
    assert cmd[0, C_CURRENT_REF] == pytest.approx(100.0 * 0.05 / (36.0 * 0.2886))


def test_batch_rows_are_independent() -> None:
    cfgs = [ControllerConfig(), replace(ControllerConfig(), mode="open-loop"), ControllerConfig()]
    ctl = Controller(cfgs, [SafetyConfig()] * 3, 1000.0)
    s = np.repeat(sample(theta=0.5, force=50.0), 3, axis=0)
    s[2, S_TRUNK_ANGLE] = 1.0
    cmd = new_commands(3)
    ctl.step(s, 1.0, cmd)
    assert list(cmd[:, C_MODE]) == [1.0, 2.0, 1.0]
    assert ctl.force_ref[0] == pytest.approx(200 * math.sin(0.5))
    assert ctl.force_ref[2] == pytest.approx(200 * math.sin(1.0))
