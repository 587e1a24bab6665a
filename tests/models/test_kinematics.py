"""Kinematics (eq. 1-3), range of motion and steerability: known answers and golden values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exo_cli.errors import ConfigError
from exo_cli.models.kinematics import (
    CalibratedSteerMap,
    beta_eq3,
    cable_displacement_chord,
    disc_transform_eq1,
    forward_kinematics_eq2,
    gap_for_beta,
    joint_tilt_rad,
    rom_check,
    rot_x,
    rot_y,
    rot_z,
    secant_moment_arm_m,
    steer_table,
)
from exo_cli.models.params import DiscDesign, SteerCalibration


def test_beta_golden_value() -> None:
    # models.md golden: beta(0.07, 0.00216) = 20.001 deg, tolerance 0.01 deg
    assert math.degrees(float(beta_eq3(0.07, 0.00216))) == pytest.approx(20.001, abs=0.01)


def test_beta_trends_of_fig2d() -> None:
    r = np.linspace(0.01, 0.1, 20)
    d = np.linspace(0.001, 0.02, 20)
    assert np.all(np.diff(beta_eq3(r, 0.005)) < 0)  # beta falls as r grows (Sec. III-A)
    assert np.all(np.diff(beta_eq3(0.05, d)) > 0)  # and grows with d
    assert float(beta_eq3(0.05, 0.0)) == pytest.approx(0.0)  # no gap, no motion


def test_gap_for_beta_inverts_eq3() -> None:
    d = gap_for_beta(math.radians(20.0), 0.07)
    assert d == pytest.approx(0.00216, abs=5e-6)  # the paper's design gap
    assert float(beta_eq3(0.07, d)) == pytest.approx(math.radians(20.0), abs=1e-12)


def test_beta_rejects_bad_geometry() -> None:
    with pytest.raises(ConfigError):
        beta_eq3(-0.07, 0.002)


@pytest.mark.parametrize("rot", [rot_x, rot_y, rot_z])
def test_rotations_are_proper(rot: object) -> None:
    m = rot(0.7)[:3, :3]  # type: ignore[operator]
    assert np.allclose(m @ m.T, np.eye(3))
    assert np.linalg.det(m) == pytest.approx(1.0)


def test_eq1_order_rot_x_then_rot_y_then_translate() -> None:
    phi, theta, spacing = 0.3, 0.5, 0.02
    t = disc_transform_eq1(phi, theta, 0.0, spacing)
    # Rot_x(phi) Rot_y(theta) (0, 0, l) worked by hand
    expected = spacing * np.array([math.sin(theta), -math.sin(phi) * math.cos(theta), math.cos(phi) * math.cos(theta)])
    assert np.allclose(t[:3, 3], expected)
    assert not np.allclose(t, rot_y(theta) @ rot_x(phi) @ disc_transform_eq1(0, 0, 0, spacing))


def test_straight_column_when_all_joints_zero() -> None:
    n, spacing = 20, 0.0235
    pose = forward_kinematics_eq2(n, spacing, end_offset_m=(0.0, 0.0, 0.01))
    expected = np.stack([np.zeros(n + 1), np.zeros(n + 1), spacing * np.arange(n + 1)], axis=1)
    assert np.allclose(pose.origins_m, expected)
    assert np.allclose(pose.end_effector[:3, 3], (0.0, 0.0, n * spacing + 0.01))
    assert np.allclose(pose.end_effector[:3, :3], np.eye(3))
    assert pose.bending_rad == pytest.approx(0.0)


def test_pure_sagittal_bending_is_a_circular_arc() -> None:
    n, spacing, phi = 20, 0.0235, math.radians(5.0)
    pose = forward_kinematics_eq2(n, spacing, phi_rad=phi)
    pts = pose.origins_m
    assert np.allclose(pts[:, 0], 0.0)  # stays in the sagittal (y-z) plane
    radius = spacing / (2.0 * math.sin(phi / 2.0))  # circumradius of the equal-sided polygon
    # centre from the first three points (circumcentre in the y-z plane)
    (ay, az), (by, bz), (cy, cz) = pts[0, 1:], pts[1, 1:], pts[2, 1:]
    den = 2 * (ay * (bz - cz) + by * (cz - az) + cy * (az - bz))
    sa, sb, sc = ay**2 + az**2, by**2 + bz**2, cy**2 + cz**2
    uy = (sa * (bz - cz) + sb * (cz - az) + sc * (az - bz)) / den
    uz = (sa * (cy - by) + sb * (ay - cy) + sc * (by - ay)) / den
    dist = np.hypot(pts[:, 1] - uy, pts[:, 2] - uz)
    assert np.allclose(dist, radius, rtol=1e-9)
    assert pose.bending_rad == pytest.approx(n * phi)


def test_frontal_and_transverse_rotations() -> None:
    n, spacing = 10, 0.02
    lateral = forward_kinematics_eq2(n, spacing, theta_rad=math.radians(2.0))
    assert np.allclose(lateral.origins_m[:, 1], 0.0)  # bends in the frontal (x-z) plane
    assert lateral.bending_rad == pytest.approx(math.radians(20.0))
    twist = forward_kinematics_eq2(n, spacing, psi_rad=math.radians(9.0))
    assert np.allclose(twist.end_effector[:3, 3], (0, 0, n * spacing))  # axial rotation: no bending
    assert np.allclose(twist.end_effector[:3, :3], rot_z(math.radians(90.0))[:3, :3])


def test_per_joint_angles_must_match_n() -> None:
    with pytest.raises(ConfigError):
        forward_kinematics_eq2(5, 0.02, phi_rad=[0.1, 0.2])


def test_joint_tilt_combines_flexion_and_lateral() -> None:
    assert float(joint_tilt_rad(0.2, 0.0)) == pytest.approx(0.2)
    assert float(joint_tilt_rad(0.2, 0.1)) > 0.2
    pose = forward_kinematics_eq2(1, 0.02, phi_rad=0.2, theta_rad=0.1)
    assert pose.bending_rad == pytest.approx(float(joint_tilt_rad(0.2, 0.1)))


def test_rom_check_of_the_prototype_and_a_short_column() -> None:
    beta = math.radians(20.0)
    rows = {r.motion: r for r in rom_check(20, beta)}
    assert all(r.ok for r in rows.values())
    assert rows["flexion"].min_discs == 4  # 70 / 20 = 3.5 -> 4
    assert rows["rotation"].min_discs == 5  # 90 / 20 = 4.5 -> 5 (if limited by beta)
    assert rows["flexion"].capacity_rad == pytest.approx(20 * beta)
    short = {r.motion: r for r in rom_check(3, beta)}
    assert not short["flexion"].ok and short["lateral flexion"].ok
    free = {r.motion: r for r in rom_check(3, beta, axial_limit_rad=math.radians(45.0))}
    assert free["rotation"].ok


def test_chord_model_golden_values() -> None:
    # models.md golden: 20 discs, offset 0.030 m: 5.23 cm at 100 deg, 3.66 cm at 70 deg
    assert 100 * float(cable_displacement_chord(math.radians(100), 20, 0.030)) == pytest.approx(5.23, abs=0.005)
    assert 100 * float(cable_displacement_chord(math.radians(70), 20, 0.030)) == pytest.approx(3.66, abs=0.005)
    # r = 70 mm as the offset would need 12.2 cm (models.md)
    assert 100 * float(cable_displacement_chord(math.radians(100), 20, 0.07)) == pytest.approx(12.2, abs=0.05)


def test_chord_model_is_linear_within_half_a_millimetre() -> None:
    b = np.radians(np.linspace(0, 100, 101))
    c = cable_displacement_chord(b, 20, 0.030)
    line = c[-1] * b / b[-1]
    assert np.max(np.abs(c - line)) < 0.5e-3
    assert secant_moment_arm_m(float(c[-1]), float(b[-1])) == pytest.approx(0.030, abs=5e-4)


def test_chord_model_hole_spacing_adds_little() -> None:
    b = math.radians(100)
    extra = cable_displacement_chord(b, 20, 0.03, 0.00216) - cable_displacement_chord(b, 20, 0.03)
    assert 0 < float(extra) < 1e-4


def test_calibrated_map_passes_the_published_points_and_inverts() -> None:
    cmap = CalibratedSteerMap.fit()
    assert float(cmap.cable_m(0.0)) == 0.0
    assert float(cmap.cable_m(math.radians(70))) == pytest.approx(0.0262, abs=1e-9)
    assert float(cmap.cable_m(math.radians(100))) == pytest.approx(0.0523, abs=1e-9)
    assert np.all(np.diff(cmap.cable_m(np.radians(np.linspace(0, 100, 50)))) > 0)
    assert cmap.bending_rad(0.0262) == pytest.approx(math.radians(70), abs=1e-9)
    # secant arms differ: 30 mm at 100 deg, 21 mm at 70 deg (models.md) - not linear
    assert secant_moment_arm_m(0.0262, math.radians(70)) == pytest.approx(0.0214, abs=5e-4)


def test_calibration_rejects_non_monotonic_points() -> None:
    with pytest.raises(ConfigError):
        SteerCalibration(bending_rad=(1.0, 2.0), cable_m=(0.03, 0.02))


def test_steer_table_has_both_models_and_the_paper_points() -> None:
    rows = steer_table(np.radians([0, 50, 70, 100, 110]), DiscDesign())
    paper = {round(math.degrees(r.bending_rad)): r.paper_m for r in rows}
    assert paper == {0: 0.0, 50: None, 70: 0.0262, 100: 0.0523, 110: None}
    assert [r.extrapolated for r in rows] == [False, False, False, False, True]
    assert rows[2].chord_m > rows[2].calibrated_m


def test_design_validation_is_one_sentence() -> None:
    with pytest.raises(ConfigError, match="radius_m"):
        DiscDesign(radius_m=-0.07)
    with pytest.raises(ConfigError, match="n_discs"):
        DiscDesign(n_discs=0)
