"""The plant file's assembly (``exo_cli.twin.identify``): the [plant] table from the named
estimates, what is identified and what is not (``twin.screen``), and each value's estimate,
interval and method in ``[identification]``; the lumped quantities of a known plant (tests)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from exo_cli.plant.sim.params import SimParams, plant_spread
from exo_cli.twin import motion, screen
from exo_cli.twin.intervals import NOMINAL
from exo_cli.twin.plantfile import Estimate, Lumped
from exo_cli.twin.regressions import SERIES_AT_N, series_stiffness, split_transmission
from exo_cli.twin.replay import (
    Recording,
)


def plant_flat(d: dict[str, float]) -> dict[str, float]:
    """Dotted [plant] keys from the named estimates (see :func:`identify` for the splits)."""
    bend = NOMINAL.cable.sheath_bend_rad
    mu_theta, eta_d, eta_b = split_transmission(d["s_in"], d["s_out"])
    gamma = NOMINAL.interface.bending_ratio
    bl_half = 0.5 * NOMINAL.motor.backlash_rad * NOMINAL.motor.pulley_radius_m
    kb = d.get("cable_stiffness_n_per_m", NOMINAL.cable.stiffness_n_per_m)
    t0 = kb * (bl_half - d["c0_m"])
    backlash = NOMINAL.motor.backlash_rad
    if t0 < 0.0:  # the offset says more play than nominal: no pretension, the play from the offset
        t0 = 0.0
        backlash = 2.0 * d["c0_m"] / NOMINAL.motor.pulley_radius_m
    flat = {
        "cable.mu": min(mu_theta / bend, 1.0),
        "motor.gear_efficiency_driving": eta_d,
        "motor.gear_efficiency_backdriven": min(eta_b, 1.0 / eta_d),
        "motor.coulomb_nm": max(d.get("coulomb", NOMINAL.motor.coulomb_nm), 0.0),
        "cable.stiffness_n_per_m": kb,
        "cable.pretension_n": t0,
        "motor.backlash_rad": backlash,
        "cable.initial_slack_m": max(d["slack_m"], 0.0),
        "cable.sheath_bend_cycle_variation": 0.0,
        "interface.stiffness_low_n_per_m": d["k_low_scaled_n_per_m"],
        "interface.stiffening_per_m": d["stiffening_scaled_per_m"],
        "interface.stiffness_scale": 1.0,
        "interface.cable_per_bend_m_per_rad": d["payout_m_per_rad"] / gamma,
        "interface.bending_ratio": gamma,
        "drive.velocity_bandwidth_hz": d["velocity_bandwidth_hz"],
        "drive.can_delay_s": d.get("command_share", 0.5) * d["round_trip_delay_s"],
        "drive.sensor_delay_s": (1.0 - d.get("command_share", 0.5)) * d["round_trip_delay_s"],
        "load_cell.lowpass_hz": d["lowpass_hz"],
        "load_cell.noise_rms_n": d["noise_rms_n"],
        "imu.latency_s": d.get("imu_latency_s", NOMINAL.imu.latency_s),
    }
    flat.update({key: d[name] for name, key in _OPTIONAL_KEYS.items() if name in d})
    return flat


#: named estimates that are [plant] keys as they are, present only once estimated (or, for the
#: drive's nuisances, only while they are probed: DRIVE_NUISANCE)
_OPTIONAL_KEYS = {
    "damping_n_s_per_m": "interface.damping_n_s_per_m",
    "slip_m": "cable.slip_distance_m",
    "current_bandwidth_hz": "drive.current_bandwidth_hz",
    "viscous_nm_s_per_rad": "motor.viscous_nm_s_per_rad",
}


def _drive_defaults() -> dict[str, float]:
    """Nominal values of every named estimate (for a drive replay before the rest is known)."""
    n = NOMINAL
    return {
        "s_in": math.exp(n.cable.mu * n.cable.sheath_bend_rad) / n.motor.gear_efficiency_driving,
        "s_out": math.exp(-n.cable.mu * n.cable.sheath_bend_rad) * n.motor.gear_efficiency_backdriven,
        "coulomb": n.motor.coulomb_nm,
        "cable_stiffness_n_per_m": n.cable.stiffness_n_per_m,
        "c0_m": 0.5 * n.motor.backlash_rad * n.motor.pulley_radius_m - n.cable.pretension_n / n.cable.stiffness_n_per_m,
        "slack_m": n.cable.initial_slack_m,
        "k_low_scaled_n_per_m": n.interface.stiffness_low_n_per_m,
        "stiffening_scaled_per_m": n.interface.stiffening_per_m,
        "payout_m_per_rad": n.interface.cable_per_bend_m_per_rad * n.interface.bending_ratio,
        "velocity_bandwidth_hz": n.drive.velocity_bandwidth_hz,
        "round_trip_delay_s": n.drive.can_delay_s + n.drive.sensor_delay_s,
        "lowpass_hz": n.load_cell.lowpass_hz,
        "noise_rms_n": n.load_cell.noise_rms_n,
    }


def params_of(d: dict[str, float]) -> SimParams:
    from exo_cli.twin.replay import params_from_flat

    return params_from_flat(plant_flat(d))


#: the named estimates screened (``twin.screen``: interval within a factor of 2, estimate inside
#: design/plant.md's range) and the [plant] key whose range applies (None: a lumped quantity,
#: the factor alone). The zero-stretch offset and the slack are positions whose zero is arbitrary:
#: a ratio of their interval's ends means nothing, they are not screened. The interface's two
#: stiffness terms are screened together on the series stiffness they make (what is told).
SCREENED: dict[str, str | None] = {
    "lowpass_hz": "load_cell.lowpass_hz",
    "noise_rms_n": "load_cell.noise_rms_n",
    "velocity_bandwidth_hz": "drive.velocity_bandwidth_hz",
    "cable_stiffness_n_per_m": "cable.stiffness_n_per_m",
    "damping_n_s_per_m": "interface.damping_n_s_per_m",
    "slip_m": "cable.slip_distance_m",
    "coulomb": "motor.coulomb_nm",
    "s_in": None,
    "s_out": None,
    "round_trip_delay_s": None,
    "payout_m_per_rad": None,
    "series_stiffness_150n": None,
}
#: what falls back with a screened value: the values derived from it
_WITH = {
    "round_trip_delay_s": ("command_share",),
    "series_stiffness_150n": ("k_low_scaled_n_per_m", "stiffening_scaled_per_m", "series_stiffness_50n"),
}


def _screen(
    est: dict[str, float],
    ci: dict[str, tuple[float, float]],
    method: dict[str, str],
    rejected: dict[str, screen.Rejected],
    names: Sequence[str],
    stated: Mapping[str, float],
) -> None:
    """Screen the estimates ``names`` that have an interval (``twin.screen``); a rejected one (and
    what is derived from it, ``_WITH``) is set to its nominal or stated value, without an
    interval, its method saying why. In place."""
    nominal = true_named(NOMINAL)
    nominal.update(true_lumped(NOMINAL))
    for name in names:
        if name not in est or name not in ci:
            continue
        key = SCREENED.get(name)
        r = screen.screen(est[name], ci[name], plant_spread(key) if key else None, nominal[name], stated.get(name))
        if r is None:
            continue
        rejected[name] = r
        for k in (name, *_WITH.get(name, ())):
            if k in est:
                est[k] = r.kept if k == name else nominal[k]
            ci.pop(k, None)
            method[k] = r.method() if k == name else f"nominal: {name} not identified ({r.reason})"


def _motion_note(recs: Sequence[Recording], motions: Sequence[motion.AnchoredAngle]) -> str:
    """The plant file's sentence on the motion the fits replayed."""
    parts = [
        f"{r.path.name}: gyro-anchored, {math.degrees(m.rms_difference_rad):.2f} deg RMS from the fused angle"
        if m.used
        else f"{r.path.name}: the measured angle ({m.reason})"
        for r, m in zip(recs, motions, strict=True)
    ]
    return (
        "The fits let the simulated wearer follow the gyro's rate integrated over each cycle and anchored to "
        "the fused angle at the upright cycle boundaries (twin.motion; the held-out replay too): "
        + "; ".join(parts)
        + "."
    )


def _ci(ci: dict[str, tuple[float, float]], k: str) -> tuple[float | None, float | None]:
    lo, hi = ci.get(k, (float("nan"), float("nan")))
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return None, None
    return float(lo), float(hi)


def _report(
    est: dict[str, float], ci: dict[str, tuple[float, float]], method: dict[str, str], flat: dict[str, float]
) -> tuple[dict[str, Estimate], dict[str, Lumped]]:
    """What each [plant] value is: an identified estimate, a split of a lumped one, or nominal."""
    params: dict[str, Estimate] = {}
    lumped: dict[str, Lumped] = {}

    def direct(key: str, name: str, scale: float = 1.0) -> None:
        lo, hi = _ci(ci, name)
        if lo is None or hi is None or name not in method:
            params[key] = Estimate(flat[key], method=method.get(name, "nominal"))
            return
        params[key] = Estimate(flat[key], lo * scale, hi * scale, method[name])

    direct("load_cell.lowpass_hz", "lowpass_hz")
    direct("load_cell.noise_rms_n", "noise_rms_n")
    direct("drive.velocity_bandwidth_hz", "velocity_bandwidth_hz")
    if "cable_stiffness_n_per_m" in method:
        direct("cable.stiffness_n_per_m", "cable_stiffness_n_per_m")
    else:
        params["cable.stiffness_n_per_m"] = Estimate(
            flat["cable.stiffness_n_per_m"],
            method="nominal",
            assumed="not separable from the interface's stiffness without the simulation's refinement",
        )
    direct("interface.damping_n_s_per_m", "damping_n_s_per_m")
    direct("cable.slip_distance_m", "slip_m")
    direct("cable.initial_slack_m", "slack_m")
    if "command_share" in ci and "round_trip_delay_s" in ci:
        # each side from the round trip and the command side's share: the interval is the box of
        # the two intervals (conservative: their errors are taken as the worst combination)
        (s_lo, s_hi), (d_lo, d_hi) = ci["command_share"], ci["round_trip_delay_s"]
        how = method.get("command_share", "the round trip's command-side share, fitted with it")
        params["drive.can_delay_s"] = Estimate(flat["drive.can_delay_s"], s_lo * d_lo, s_hi * d_hi, how)
        params["drive.sensor_delay_s"] = Estimate(
            flat["drive.sensor_delay_s"], (1.0 - s_hi) * d_lo, (1.0 - s_lo) * d_hi, how
        )
    else:
        half = "split equally between can_delay_s and sensor_delay_s (only their sum, the round trip, is told)"
        for key in ("drive.can_delay_s", "drive.sensor_delay_s"):
            params[key] = Estimate(flat[key], method="split of the lumped round_trip_delay_s", assumed=half)
    tx_assumed = (
        "only the two branch slopes are told (mu Theta and the gear efficiencies act together); split with "
        "motor.gear_efficiency_driving nominal and cable.sheath_bend_rad nominal"
    )
    for key in ("cable.mu", "motor.gear_efficiency_driving", "motor.gear_efficiency_backdriven"):
        params[key] = Estimate(
            flat[key], method="split of the lumped transmission_in / transmission_out", assumed=tx_assumed
        )
    k_assumed = "interface.stiffness_scale = 1: only k_low x scale and stiffening x scale are told"
    params["interface.stiffness_low_n_per_m"] = Estimate(
        flat["interface.stiffness_low_n_per_m"], method="lumped k_low_scaled", assumed=k_assumed
    )
    params["interface.stiffening_per_m"] = Estimate(
        flat["interface.stiffening_per_m"], method="lumped stiffening_scaled", assumed=k_assumed
    )
    params["interface.stiffness_scale"] = Estimate(1.0, method="assumed", assumed=k_assumed)
    g_assumed = (
        "interface.bending_ratio nominal: only the pay-out per radian of trunk flexion (gamma x cable per bend) is told"
    )
    params["interface.cable_per_bend_m_per_rad"] = Estimate(
        flat["interface.cable_per_bend_m_per_rad"], method="split of lumped payout_m_per_rad", assumed=g_assumed
    )
    t_assumed = "motor.backlash_rad nominal: only the zero-stretch offset c0 = backlash/2 - T0/k_b is told"
    params["cable.pretension_n"] = Estimate(
        flat["cable.pretension_n"], method="split of lumped zero_stretch_offset_m", assumed=t_assumed
    )
    if _ci(ci, "coulomb")[0] is not None and "coulomb" in method:
        direct("motor.coulomb_nm", "coulomb")
    else:
        params["motor.coulomb_nm"] = Estimate(
            flat["motor.coulomb_nm"],
            method=method["coulomb"]
            if method.get("coulomb", "").startswith("not identified")
            else "intercepts of current against force (no interval)",
        )
    params["cable.sheath_bend_cycle_variation"] = Estimate(0.0, method="assumed", assumed="a replay is the mean plant")

    def lump(name: str, key: str, unit: str, meaning: str, m: str | None = None) -> None:
        lo, hi = _ci(ci, key)
        lumped[name] = Lumped(est[key], lo, hi, m or method.get(key, "nominal"), unit=unit, meaning=meaning)

    lump(
        "transmission_in",
        "s_in",
        "1",
        "motor-end torque per N at the exo end x G/r, reeling in: exp(mu Theta) / eta_driving",
    )
    lump("transmission_out", "s_out", "1", "the same paying out: exp(-mu Theta) x eta_backdriven")
    lump("round_trip_delay_s", "round_trip_delay_s", "s", "drive.can_delay_s + drive.sensor_delay_s")
    lump(
        "payout_m_per_rad",
        "payout_m_per_rad",
        "m/rad",
        "cable paid out per radian of trunk flexion: bending_ratio x cable_per_bend",
    )
    # refined together with the cable's stiffness, each has an interval (wide where the three
    # trade off: the series stiffness below is what the recordings tell best)
    lump(
        "k_low_scaled_n_per_m",
        "k_low_scaled_n_per_m",
        "N/m",
        "interface stiffness at zero force: stiffness_low x stiffness_scale",
    )
    lump(
        "stiffening_scaled_per_m",
        "stiffening_scaled_per_m",
        "1/m",
        "interface stiffening: stiffening_per_m x stiffness_scale",
    )
    for f_ in SERIES_AT_N:
        name = f"series_stiffness_{int(f_)}n"
        lump(name, name, "N/m", f"tangent stiffness pulley-to-back at {f_:g} N: interface in series with the cable")
    lump("zero_stretch_offset_m", "c0_m", "m", "backlash/2 x pulley radius - pretension / cable stiffness")
    return params, lumped


def true_lumped(p: SimParams) -> dict[str, float]:
    """The lumped quantities of a known plant (for tests: what identification should find)."""
    theta = p.cable.mu * p.cable.sheath_bend_rad
    return {
        "transmission_in": math.exp(theta) / p.motor.gear_efficiency_driving,
        "transmission_out": math.exp(-theta) * p.motor.gear_efficiency_backdriven,
        "round_trip_delay_s": p.drive.can_delay_s + p.drive.sensor_delay_s,
        "payout_m_per_rad": p.interface.bending_ratio * p.interface.cable_per_bend_m_per_rad,
        "k_low_scaled_n_per_m": p.interface.stiffness_low_n_per_m * p.interface.stiffness_scale,
        "stiffening_scaled_per_m": p.interface.stiffening_per_m * p.interface.stiffness_scale,
        **{
            f"series_stiffness_{int(f_)}n": series_stiffness(
                p.interface.stiffness_low_n_per_m * p.interface.stiffness_scale,
                p.interface.stiffening_per_m * p.interface.stiffness_scale,
                p.cable.stiffness_n_per_m,
                f_,
            )
            for f_ in SERIES_AT_N
        },
        "zero_stretch_offset_m": 0.5 * p.motor.backlash_rad * p.motor.pulley_radius_m
        - p.cable.pretension_n / p.cable.stiffness_n_per_m,
        "cable.stiffness_n_per_m": p.cable.stiffness_n_per_m,
        "cable.initial_slack_m": p.cable.initial_slack_m,
        "drive.velocity_bandwidth_hz": p.drive.velocity_bandwidth_hz,
        "drive.can_delay_s": p.drive.can_delay_s,
        "drive.sensor_delay_s": p.drive.sensor_delay_s,
        "drive.velocity_integral_ratio": p.drive.velocity_integral_ratio,
        "interface.damping_n_s_per_m": p.interface.damping_n_s_per_m,
        "cable.slip_distance_m": p.cable.slip_distance_m,
        "motor.coulomb_nm": p.motor.coulomb_nm,
        "load_cell.lowpass_hz": p.load_cell.lowpass_hz,
        "load_cell.noise_rms_n": p.load_cell.noise_rms_n,
    }


def true_named(p: SimParams) -> dict[str, float]:
    """The named estimates of a known plant, as :func:`params_of` takes them (for tests and
    benchmarks: the plant around a fit set to the truth)."""
    tl = true_lumped(p)
    rt = tl["round_trip_delay_s"]
    return {
        "s_in": tl["transmission_in"],
        "s_out": tl["transmission_out"],
        "coulomb": p.motor.coulomb_nm,
        "cable_stiffness_n_per_m": p.cable.stiffness_n_per_m,
        "c0_m": tl["zero_stretch_offset_m"],
        "slack_m": p.cable.initial_slack_m,
        "k_low_scaled_n_per_m": tl["k_low_scaled_n_per_m"],
        "stiffening_scaled_per_m": tl["stiffening_scaled_per_m"],
        "payout_m_per_rad": tl["payout_m_per_rad"],
        "velocity_bandwidth_hz": p.drive.velocity_bandwidth_hz,
        "round_trip_delay_s": rt,
        "command_share": p.drive.can_delay_s / rt,
        "lowpass_hz": p.load_cell.lowpass_hz,
        "noise_rms_n": p.load_cell.noise_rms_n,
        "damping_n_s_per_m": p.interface.damping_n_s_per_m,
        "slip_m": p.cable.slip_distance_m,
        "current_bandwidth_hz": p.drive.current_bandwidth_hz,
        "viscous_nm_s_per_rad": p.motor.viscous_nm_s_per_rad,
        "imu_latency_s": p.imu.latency_s,
    }
