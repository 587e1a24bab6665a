"""L5/S1 biomechanics, eq. 9-11 with the corrections of models.md: golden values and replays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exo_cli.errors import ConfigError
from exo_cli.models.biomechanics import (
    compression_eq10,
    cosine_assistance_n,
    erector_force_eq9,
    exo_force_n,
    peak_compression_static,
    raised_cosine_trajectory,
    replay,
    replay_paper_lift,
    replay_recorded,
    shear_eq11,
    spine_loads,
    trunk_torque_eq13,
)
from exo_cli.models.params import BodyParams, Transmission, describe

G = 9.81
M_BODY, M_LOAD, L_COM, L_LOAD, D_EXO = 42.12, 15.0, 0.331, 0.45, 0.35  # models.md golden set


def golden(d_e: float) -> BodyParams:
    body = BodyParams(erector_arm_m=d_e)
    assert body.upper_mass_kg == pytest.approx(M_BODY)
    assert (body.com_distance_m, body.load_mass_kg, body.load_distance_m, body.exo_arm_m) == (
        L_COM,
        M_LOAD,
        L_LOAD,
        D_EXO,
    )
    return body


def loads(theta_deg: float, f_exo: float, d_e: float) -> tuple[float, float, float]:
    res = spine_loads(math.radians(theta_deg), f_exo, golden(d_e))
    return float(res.erector_n), float(res.compression_n), float(res.shear_n)


# --- golden values of models.md (tolerance 1 N) ------------------------------------------------


def test_golden_90deg_without_assistance() -> None:
    f_e, f_p, f_s = loads(90, 0.0, 0.05)
    assert (f_e, f_p, f_s) == (
        pytest.approx(4060, abs=1),
        pytest.approx(4060, abs=1),
        pytest.approx(560, abs=1),
    )


def test_golden_90deg_with_250n() -> None:
    f_e, f_p, f_s = loads(90, 250.0, 0.05)
    assert (f_e, f_p, f_s) == (
        pytest.approx(2310, abs=1),
        pytest.approx(2310, abs=1),
        pytest.approx(310, abs=1),
    )


def test_golden_90deg_erector_arm_6cm() -> None:
    assert loads(90, 0.0, 0.06)[1] == pytest.approx(3383, abs=1)
    assert loads(90, 250.0, 0.06)[1] == pytest.approx(1925, abs=1)


def test_golden_60_and_30_deg() -> None:
    assert loads(60, 0.0, 0.05)[1] == pytest.approx(3796, abs=1)
    f_e, f_p, _ = loads(30, 250.0, 0.05)
    assert f_e == pytest.approx(280, abs=1)
    assert f_p == pytest.approx(765, abs=1)


def test_golden_peak_compression_over_theta() -> None:
    theta = np.radians(np.linspace(0, 110, 110_001))
    f_p = spine_loads(theta, 0.0, golden(0.05)).compression_n
    i = int(np.argmax(f_p))
    assert f_p[i] == pytest.approx(4098, abs=1)
    assert math.degrees(theta[i]) == pytest.approx(82, abs=0.5)
    peak, angle = peak_compression_static(golden(0.05))
    assert peak == pytest.approx(f_p[i], abs=0.01)
    assert angle == pytest.approx(theta[i], abs=1e-4)


# --- the equations and the corrections ----------------------------------------------------------


def test_published_equations_with_constant_levers() -> None:
    f_e = erector_force_eq9(100.0, 0.35, 15.0, 0.4, 40.0, 0.3, 0.05, G)
    assert float(f_e) == pytest.approx((-35.0 + 15 * G * 0.4 + 40 * G * 0.3) / 0.05)
    assert float(compression_eq10(1000.0, 40.0, 15.0, 0.0, G)) == pytest.approx(1000 + 55 * G)
    assert float(shear_eq11(100.0, 40.0, 15.0, math.pi / 2, G)) == pytest.approx(55 * G - 100)


def test_levers_are_horizontal() -> None:
    body = golden(0.05)
    upright = spine_loads(0.0, 0.0, body)
    assert float(upright.gravity_moment_nm) == pytest.approx(0.0)
    assert float(upright.compression_n) == pytest.approx((M_BODY + M_LOAD) * G)
    half = spine_loads(math.radians(30), 0.0, body)
    moment_90 = G * (M_BODY * L_COM + M_LOAD * L_LOAD)
    assert float(half.gravity_moment_nm) == pytest.approx(0.5 * moment_90)


def test_erector_force_is_clipped_and_reported() -> None:
    res = spine_loads(math.radians(10), 250.0, golden(0.05))
    assert float(res.erector_unclipped_n) < 0
    assert float(res.erector_n) == 0.0
    assert bool(res.clipped)
    w = (M_BODY + M_LOAD) * G
    assert float(res.compression_n) == pytest.approx(w * math.cos(math.radians(10)))


def test_disc_angle_apart_from_trunk_angle_projects_the_assistance() -> None:
    body = golden(0.05)
    theta, alpha, f = math.radians(80), math.radians(50), 200.0
    res = spine_loads(theta, f, body, disc_angle_rad=alpha)
    w = (M_BODY + M_LOAD) * G
    assert float(res.shear_n) == pytest.approx(-f * math.cos(theta - alpha) + w * math.sin(alpha))
    f_e = float(res.erector_n)
    assert float(res.compression_n) == pytest.approx(f_e + w * math.cos(alpha) - f * math.sin(theta - alpha))
    same = spine_loads(theta, f, body, disc_angle_rad=theta)
    plain = spine_loads(theta, f, body)
    assert float(same.shear_n) == pytest.approx(float(plain.shear_n))
    assert float(same.erector_n) == pytest.approx(float(res.erector_n))  # moment unaffected


def test_negative_assistance_is_refused() -> None:
    with pytest.raises(ConfigError):
        spine_loads(1.0, -10.0)


def test_transmission_keeps_tension_force_and_moment_apart() -> None:
    tension = np.array([-5.0, 0.0, 200.0])
    assert np.allclose(exo_force_n(tension, Transmission()), [0, 0, 200])
    lever = Transmission.cable_lever(0.030, 0.35)
    assert lever.exo_force_per_tension == pytest.approx(0.030 / 0.35)
    assert np.allclose(exo_force_n(tension, lever) * 0.35, [0, 0, 6.0])  # T r1, in N m
    assert float(trunk_torque_eq13(200.0, 0.030)) == pytest.approx(6.0)
    res = spine_loads(math.radians(90), exo_force_n(200.0, Transmission()), golden(0.06))
    assert float(res.exo_moment_nm) == pytest.approx(70.0)


def test_subject_scaling() -> None:
    ref = BodyParams.for_subject()
    assert ref == BodyParams()
    big = BodyParams.for_subject(100.0, 1.90, load_mass_kg=20.0)
    assert big.upper_mass_kg == pytest.approx(0.54 * 100.0)
    assert big.com_distance_m == pytest.approx(0.331 * 1.90 / 1.75)
    assert big.exo_arm_m == pytest.approx(0.35 * 1.90 / 1.75)
    assert big.load_mass_kg == 20.0
    assert BodyParams.for_subject(60.0, 1.60, exo_arm_m=0.35).exo_arm_m == 0.35


def test_parameters_carry_sources_and_validate() -> None:
    rows = describe(BodyParams())
    assert all(r["source"] and r["unit"] for r in rows)
    with pytest.raises(ConfigError, match="body_mass_kg"):
        BodyParams(body_mass_kg=-1.0)
    with pytest.raises(ConfigError, match="upper_mass_fraction"):
        BodyParams(upper_mass_fraction=1.5)


# --- replays ------------------------------------------------------------------------------------


def test_profiles_of_the_paper_lift() -> None:
    t = np.array([0.0, 2.0, 4.0])
    assert np.allclose(cosine_assistance_n(t, 250.0, 4.0), [250.0, 250 * math.cos(math.pi / 4), 0])
    theta = raised_cosine_trajectory(t, math.radians(110), 4.0)
    assert np.allclose(np.degrees(theta), [110.0, 55.0, 0.0])


def test_paper_lift_replay_against_models_md() -> None:
    rep = replay_paper_lift(BodyParams(erector_arm_m=0.06))
    comp, shear = rep.reductions["compression"], rep.reductions["shear"]
    # shear 560 -> 339 N (models.md), to 1 N
    assert shear.peak_without == pytest.approx(560, abs=1)
    assert shear.peak_with == pytest.approx(339, abs=1)
    # the static model cannot exceed its closed-form bound: 3429 N with these parameters
    bound, _ = peak_compression_static(BodyParams(erector_arm_m=0.06))
    assert comp.peak_without == pytest.approx(bound, abs=0.5)
    # models.md quotes 3429 -> 2211 N (-36 %), to its 1 N tolerance
    assert comp.peak_without == pytest.approx(3429, abs=1)
    assert comp.peak_with == pytest.approx(2211, abs=1)
    assert 1.2 < comp.time_peak_without_s < 1.7  # "compression peak near 1.4 s"
    assert comp.peak_to_peak_pct == pytest.approx(36, abs=1)
    assert shear.peak_to_peak_pct == pytest.approx(39, abs=1)
    # the same-instant reduction can only be larger: the assisted peak is the assisted maximum
    for red in rep.reductions.values():
        assert red.same_instant_pct >= red.peak_to_peak_pct - 1e-9
    assert rep.clipped_samples > 0  # 250 cos(pi t/8) over-assists near upright


def test_replay_checks_shapes() -> None:
    with pytest.raises(ConfigError):
        replay(np.arange(3.0), np.zeros(4), 0.0)


def _recording() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(0.0, 18.0, 0.01)
    cyc = np.where((t >= 1) & (t < 17), np.floor((t - 1) / 8), -1).astype(np.int32)
    ph = np.mod(t - 1, 8) / 8
    theta = np.where(cyc >= 0, np.radians(100) * 0.5 * (1 - np.cos(2 * np.pi * ph)), 0.0)
    gain = np.where(cyc == 1, 100.0, 200.0)
    tension = gain * np.sin(theta)
    return t, theta, tension, cyc


def test_recorded_relief_per_cycle() -> None:
    t, theta, tension, cyc = _recording()
    rel = replay_recorded(t, theta, tension, cyc)
    assert [c.cycle for c in rel.cycles] == [0, 1]
    c0, c1 = rel.cycles
    assert c0.peak_tension_n == pytest.approx(200.0, abs=0.5)
    assert c0.peak_f_exo_n == pytest.approx(c0.peak_tension_n)
    assert c0.peak_exo_moment_nm == pytest.approx(0.35 * c0.peak_f_exo_n)
    red0, red1 = c0.reductions["compression"], c1.reductions["compression"]
    assert red0.peak_without == pytest.approx(red1.peak_without)  # same motion
    assert red0.peak_to_peak_pct > red1.peak_to_peak_pct > 0  # more force, more relief
    assert c0.mean_compression_pct > 0
    assert rel.pooled.n_samples == c0.n_samples + c1.n_samples
    # an explicit transmission scales the relief down
    tr = Transmission.cable_lever(0.03, 0.35)
    lever = replay_recorded(t, theta, tension, cyc, transmission=tr)
    assert lever.cycles[0].reductions["compression"].peak_to_peak_pct < 0.15 * red0.peak_to_peak_pct


def test_recorded_relief_needs_cycles() -> None:
    t, theta, tension, _ = _recording()
    with pytest.raises(ConfigError, match="cycle"):
        replay_recorded(t, theta, tension, np.full(t.size, -1))
