"""The supervisor on hand-made sensor rows: each limit stops, nominal rows do not, and the rate
checks allow for the real time between samples (a stalled host sees several ticks in one)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exo_cli.plant import base as columns
from exo_cli.plant.base import (
    FLAG_ENABLED,
    FLAG_WATCHDOG,
    S_DRIVE_FLAGS,
    S_FORCE,
    S_TIME,
    S_TRUNK_ANGLE,
    new_sensors,
)
from exo_cli.protocol.schema import SafetyConfig
from exo_cli.safety import supervisor as sup


def row(t: float = 1.0, **cols: float) -> np.ndarray:
    s = new_sensors(1)
    s[0, S_TIME] = t
    s[0, S_DRIVE_FLAGS] = FLAG_ENABLED
    s[0, S_TRUNK_ANGLE] = 0.5
    s[0, S_FORCE] = 100.0
    for name, value in cols.items():
        s[0, getattr(columns, name)] = value
    return s


@pytest.mark.parametrize(
    ("cols", "code"),
    [
        ({"S_FORCE": 301.0}, sup.FORCE_LIMIT),
        ({"S_FORCE": math.nan}, sup.NON_FINITE),
        ({"S_DRIVE_AGE": 0.0101}, sup.DRIVE_TIMEOUT),
        ({"S_IMU_AGE": 0.0201}, sup.IMU_TIMEOUT),
        ({"S_TRUNK_ANGLE": 2.6}, sup.ANGLE_RANGE),
        ({"S_DRIVE_FLAGS": FLAG_ENABLED | FLAG_WATCHDOG}, sup.WATCHDOG),
    ],
)
def test_each_limit_stops(cols: dict[str, float], code: int) -> None:
    s = sup.Supervisor([SafetyConfig()], 1000.0)
    assert s.check(row()) == 0
    assert s.check(row(t=1.001, **cols)) == 1
    assert s.codes[0] == code


def test_nominal_rows_do_not_stop() -> None:
    s = sup.Supervisor([SafetyConfig()], 1000.0)
    for k in range(100):
        assert s.check(row(t=1.0 + k * 1e-3, S_FORCE=100.0 + 0.5 * k, S_TRUNK_ANGLE=0.5 + 1e-3 * k)) == 0


def test_rate_checks_allow_for_the_time_between_samples() -> None:
    s = sup.Supervisor([SafetyConfig()], 1000.0)
    s.check(row(t=1.0, S_TRUNK_ANGLE=0.5))
    # 0.2 rad in one 1 ms tick: a sensor fault (max 0.1 rad per tick)
    assert s.check(row(t=1.001, S_TRUNK_ANGLE=0.7)) == 1
    assert s.codes[0] == sup.IMU_IMPLAUSIBLE
    s = sup.Supervisor([SafetyConfig()], 1000.0)
    s.check(row(t=1.0, S_TRUNK_ANGLE=0.5))
    # the same change after a 5 ms stall of the host: plausible (0.04 rad per tick)
    assert s.check(row(t=1.005, S_TRUNK_ANGLE=0.7)) == 0


def reel_in(s: sup.Supervisor, forces: np.ndarray, rad_per_tick: float = 0.05) -> int:
    """Feed rows of a motor reeling in (position rising) at the given measured forces; return the
    tick of the first stop or -1. The supervisor was told the drive is in velocity mode."""
    cmd = np.zeros((1, 3))
    cmd[0, 0], cmd[0, 1] = 1.0, rad_per_tick * 1000.0
    for k, force in enumerate(forces):
        r = row(
            t=1.0 + k * 1e-3,
            S_FORCE=float(force),
            S_MOTOR_POSITION=k * rad_per_tick,
            S_MOTOR_VELOCITY=rad_per_tick * 1000.0,
        )
        if s.check(r):
            return k
        s.note(cmd)
    return -1


def test_takeup_check_survives_an_offset_near_the_slack_threshold() -> None:
    """A broken cable read through a +5 N load-cell offset hovers about slack_force_n (5 N): with
    the hysteresis up to taut_force_n the count of cable reeled in without force is not
    restarted at each crossing, and the stop comes after max_takeup_m (50 mm = 36 rad here)."""
    hovering = 5.0 + 0.2 * np.sin(np.arange(2000) * 0.7)
    s = sup.Supervisor([SafetyConfig()], 1000.0)
    k = reel_in(s, hovering)
    assert s.codes[0] == sup.CABLE_TAKEUP
    per_rad = 0.05 / 36.0  # nameplate: pulley radius / gear ratio
    first_low = int(np.argmax(hovering < 5.0))
    assert (k - first_low) * 0.05 * per_rad == pytest.approx(0.05, abs=0.002)
    # the same crossings without the hysteresis (taut at slack): the count restarts, no stop
    s = sup.Supervisor([SafetyConfig(taut_force_n=5.0)], 1000.0)
    assert reel_in(s, hovering) == -1


def test_a_taut_cable_resets_the_takeup_count() -> None:
    """Reeling in while the force rises above taut_force_n is a taut cable: no stop."""
    forces = np.concatenate([np.full(500, 3.0), np.linspace(3.0, 60.0, 1500)])
    s = sup.Supervisor([SafetyConfig()], 1000.0)
    assert reel_in(s, forces, rad_per_tick=0.02) == -1


def hold(s: sup.Supervisor, force_n: float, current_a: float, velocity_rad_s: float, seconds: float) -> int:
    """Feed a steady row (velocity mode) for ``seconds``; return the tick of the first stop or -1."""
    cmd = np.zeros((1, 3))
    cmd[0, 0], cmd[0, 1] = 1.0, velocity_rad_s
    for k in range(int(round(seconds * 1000))):
        r = row(
            t=1.0 + k * 1e-3,
            S_FORCE=force_n,
            S_MOTOR_CURRENT=current_a,
            S_MOTOR_VELOCITY=velocity_rad_s,
            S_MOTOR_POSITION=velocity_rad_s * k * 1e-3,
        )
        if s.check(r):
            return k
        s.note(cmd)
    return -1


# the seed-21 plant of exo_cli.twin.recovery (0.0497 N m of motor Coulomb friction) reeling the
# cable in at 6.2 N during the force ramp-in: 0.243 A (50.5 N through 207.8 N/A) at 3.46 rad/s
RAMP_IN = {"current_a": 0.243, "velocity_rad_s": 3.46}


def test_motor_friction_at_low_force_is_not_a_load_cell_fault() -> None:
    """The current of the motor's Coulomb friction (up to 36 N of cable force) reads as a ratio
    of 0.12 at 6 N: with the friction allowed for, no stop; without it (the bare ratio), a stop
    after force_check_time_s."""
    assert hold(sup.Supervisor([SafetyConfig()], 1000.0), 6.16, seconds=1.0, **RAMP_IN) == -1
    bare = SafetyConfig(force_check_coulomb_nm=0.0, force_check_viscous_nm_s_per_rad=0.0)
    s = sup.Supervisor([bare], 1000.0)
    assert hold(s, 6.16, seconds=1.0, **RAMP_IN) == pytest.approx(200, abs=2)
    assert s.codes[0] == sup.LOAD_CELL_DISAGREES


@pytest.mark.parametrize("force_n", [0.0, -2.0, 1.5])
def test_a_zeroed_load_cell_is_still_a_fault_at_the_same_current(force_n: float) -> None:
    """The same current with the load cell reading zero (unplugged, zeroed, or drifted down to
    it): the motor pushes 50 N where friction explains at most 36 + 2.5: stop after 0.2 s."""
    s = sup.Supervisor([SafetyConfig()], 1000.0)
    assert hold(s, force_n, seconds=1.0, **RAMP_IN) == pytest.approx(200, abs=2)
    assert s.codes[0] == sup.LOAD_CELL_DISAGREES
    assert "load cell and motor current disagree" in sup.describe(int(s.codes[0]), float(s.detail[0]))


@pytest.mark.parametrize(
    ("force_n", "current_a"),
    [
        (150.0, 3.0),  # high force: the bare ratio decides as before (150 < 0.3 x 623 N)
        (60.0, 1.0),  # 60 < 0.3 x 208 N, and 60 x 2.5 < 208 - 36 - 2.5
        (250.0, 45.0 / 207.8),  # reads high: 250 N against 45 N of current (ratio 5.6), as before
    ],
)
def test_disagreement_away_from_the_friction_band_still_stops(force_n: float, current_a: float) -> None:
    s = sup.Supervisor([SafetyConfig()], 1000.0)
    assert hold(s, force_n, current_a, 3.46, seconds=1.0) == pytest.approx(200, abs=2)
    assert s.codes[0] == sup.LOAD_CELL_DISAGREES


def test_the_allowance_leaves_the_ratio_alone_where_the_force_dominates() -> None:
    """Above about f / (1 / ratio_min - gain_max) = 45 N the friction term cannot save a reading
    the bare ratio condemns: at 100 N a current implying 340 N (ratio 0.29) stops either way."""
    for cfg in (SafetyConfig(), SafetyConfig(force_check_coulomb_nm=0.0, force_check_viscous_nm_s_per_rad=0.0)):
        s = sup.Supervisor([cfg], 1000.0)
        assert hold(s, 100.0, 340.0 / 207.8, 3.46, seconds=1.0) == pytest.approx(200, abs=2)
    # and just inside the ratio (0.31), no stop with or without the allowance
    assert hold(sup.Supervisor([SafetyConfig()], 1000.0), 100.0, 322.0 / 207.8, 3.46, seconds=1.0) == -1


def test_back_driven_friction_at_high_force_is_not_a_load_cell_fault() -> None:
    """Paying out at 210 N on a plant with 0.05 N m Coulomb and 1e-3 N m s/rad viscous friction
    and mu = 0.2 (design/plant.md's corner): the current implies only 50 N (ratio 4.2), which the
    back-driven gear and capstan (0.385 x 210 = 81 N) less the friction (36 + 7 N) explain."""
    assert hold(sup.Supervisor([SafetyConfig()], 1000.0), 210.0, 50.0 / 207.8, -10.0, seconds=1.0) == -1
    bare = SafetyConfig(force_check_coulomb_nm=0.0, force_check_viscous_nm_s_per_rad=0.0)
    s = sup.Supervisor([bare], 1000.0)
    assert hold(s, 210.0, 50.0 / 207.8, -10.0, seconds=1.0) == pytest.approx(200, abs=2)
    assert s.codes[0] == sup.LOAD_CELL_DISAGREES


def test_a_load_cell_reading_high_over_a_slack_cable_is_still_a_fault() -> None:
    """A load cell drifted up to 211 N while the loop pays a slack cable out at the speed limit:
    the motor pushes (-48 N of current), which no tension can give; the friction allowance stops
    growing at the stoop's 2 cm/s, so the top speed cannot explain it away: stop after 0.2 s."""
    s = sup.Supervisor([SafetyConfig()], 1000.0)
    assert hold(s, 211.0, -48.0 / 207.8, -157.0, seconds=1.0) == pytest.approx(200, abs=2)
    assert s.codes[0] == sup.LOAD_CELL_DISAGREES
