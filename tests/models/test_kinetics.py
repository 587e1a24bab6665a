"""Disc force balance, eq. 4-8, for odd and even numbers of discs."""

from __future__ import annotations

import math

import pytest

from exo_cli.errors import ConfigError
from exo_cli.models.kinetics import (
    FLAGS,
    disc_forces_eq4_8,
    distal_disc_forces_eq4,
    inner_disc_forces_eq5,
    kinetic_angle_eq4,
)

R1, R2, FC = 0.030, 0.015, 200.0


def test_distal_disc_eq4_by_hand() -> None:
    f_a, f_r = distal_disc_forces_eq4(FC, R1, R2)
    assert f_a == pytest.approx(400.0)  # 200 x 30/15
    assert f_r == pytest.approx(200.0 * math.sqrt(0.03**2 + 0.015**2) / 0.015)  # 447.21 N
    # three-force balance: the joint reaction closes the triangle of F_c and F_an
    assert f_r**2 == pytest.approx(FC**2 + f_a**2)
    assert kinetic_angle_eq4(R1, R2) == pytest.approx(math.atan(2.0))


def test_eq5_inner_disc_is_twice_the_distal_backbone_reaction() -> None:
    f_an, f_rn = distal_disc_forces_eq4(FC, R1, R2)
    f_a, f_r = inner_disc_forces_eq5(f_rn, R1, R2)
    assert f_r == f_rn
    assert f_a == pytest.approx(2.0 * f_an)


@pytest.mark.parametrize("n", [1, 2, 7, 19, 20])
def test_table_rows_follow_eq6(n: int) -> None:
    table = disc_forces_eq4_8(n, FC, R1, R2)
    assert [r.disc for r in table.rows] == [*range(n, 0, -1), 0]
    f_r = FC * math.hypot(R1, R2) / R2
    assert table.rows[0].backbone_n == pytest.approx(FC * R1 / R2)
    for row in table.rows[1:-1]:
        assert row.backbone_n == pytest.approx(2.0 * FC * R1 / R2)
    for row in table.rows:
        assert row.joint_n == pytest.approx(f_r)
    assert table.base.backbone_n == pytest.approx(f_r)  # eq. 7/8: F_a0 = F_r1


def test_odd_and_even_bases() -> None:
    odd = disc_forces_eq4_8(19, FC, R1, R2)
    even = disc_forces_eq4_8(20, FC, R1, R2)
    assert odd.parity == "odd" and odd.base.moment_nm == 0.0
    assert even.parity == "even"
    assert even.base.moment_nm == pytest.approx(2.0 * even.base.backbone_n * R2)  # eq. 8
    assert "even-moment" in even.flags and "even-moment" not in odd.flags
    assert {"bending-ignored", "base-reaction-magnitude", "fig3-caption"} <= set(odd.flags)
    assert all(flag in FLAGS for flag in even.flags)


def test_forces_scale_with_the_cable_force() -> None:
    a = disc_forces_eq4_8(20, 100.0, R1, R2)
    b = disc_forces_eq4_8(20, 300.0, R1, R2)
    assert b.base.moment_nm == pytest.approx(3.0 * a.base.moment_nm)
    assert disc_forces_eq4_8(20, 0.0, R1, R2).base.backbone_n == 0.0


def test_bad_inputs_raise_config_errors() -> None:
    with pytest.raises(ConfigError, match="cannot push"):
        disc_forces_eq4_8(20, -5.0, R1, R2)
    with pytest.raises(ConfigError):
        disc_forces_eq4_8(0, FC, R1, R2)
    with pytest.raises(ConfigError):
        disc_forces_eq4_8(20, FC, R1, 0.0)
