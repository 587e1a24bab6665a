"""The recovery check of issue 12: plants drawn at random across ``design/plant.md``'s ranges,
each run closed loop, its files stripped of ``/truth`` and of the plant values, identified, and
the identified intervals and replay fits compared with the truth. Used by the heavy test and by
``benchmarks/bench_twin.py``; not part of the command line."""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from exo_cli.plant.sim.params import SimParams, plant_spread

#: what the draw varies, in this order (the order of the random draws): every plant parameter
#: design/plant.md gives a range for ([E]; ``params.plant_spread``), but the IMU's rate (the rig's
#: is fixed at 500 Hz) and the drive's current clamp (never reached: 1.5 A of 15-22 A, plant.md
#: "the actuator never saturates")
DRAWN = (
    "cable.mu",
    "cable.stiffness_n_per_m",
    "cable.pretension_n",
    "cable.slip_distance_m",
    "interface.stiffness_low_n_per_m",
    "interface.stiffness_scale",
    "interface.damping_n_s_per_m",
    "interface.bending_ratio",
    "drive.velocity_bandwidth_hz",
    "drive.current_bandwidth_hz",
    "drive.can_delay_s",
    "drive.sensor_delay_s",
    "load_cell.full_scale_n",
    "load_cell.lowpass_hz",
    "load_cell.noise_rms_n",
    "motor.coulomb_nm",
    "motor.viscous_nm_s_per_rad",
    "motor.backlash_rad",
    "imu.latency_s",
    "imu.angle_noise_rad",
    "imu.dynamic_error_rad",
    "imu.gyro_noise_density",
)
RANGES: dict[str, tuple[float, float]] = {k: plant_spread(k) for k in DRAWN}
#: the sheath's total bend (plant.md: pi/2 to 2 pi), drawn with mu so that mu * Theta stays within
#: plant.md's 0.1-0.6 (its ranges of mu and Theta alone would allow up to 1.26)
SHEATH_BEND_RAD = plant_spread("cable.sheath_bend_rad")
MU_THETA = (0.1, 0.6)


def draw_plant(rng: np.random.Generator) -> dict[str, float]:
    flat = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in RANGES.items()}
    # tangent stiffness 10-20 N/mm near 200 N: the stiffening from the drawn k_low
    k200 = float(rng.uniform(10_000.0, 20_000.0))
    flat["interface.stiffening_per_m"] = (k200 - flat["interface.stiffness_low_n_per_m"]) / 200.0
    while True:  # rejection: (mu, Theta) uniform over the part of their box inside MU_THETA
        bend = float(rng.uniform(*SHEATH_BEND_RAD))
        if MU_THETA[0] <= flat["cable.mu"] * bend <= MU_THETA[1]:
            break
        flat["cable.mu"] = float(rng.uniform(*RANGES["cable.mu"]))
    flat["cable.sheath_bend_rad"] = bend
    return flat


def subject_overrides(flat: dict[str, float]) -> dict[str, Any]:
    """The draw as protocol overrides of every subject's own plant table: a subject's
    ``[subjects.plant]`` values win over the protocol's ``[plant]``, so a draw set at the protocol
    level would leave the keys a subject sets (stoop-8s.toml's S1 sets the interface's stiffness
    scale and bending ratio) at the subject's values."""
    return {f"subjects.*.plant.{k}": v for k, v in flat.items()}


def strip(path: Path) -> None:
    """Remove /truth and every plant value from a trial file, in place."""
    import h5py

    with h5py.File(path, "r+") as f:
        if "truth" in f:
            del f["truth"]
        cfg = json.loads(f.attrs["config_json"])
        cfg["plant"] = {}
        cfg["protocol"]["plant"] = {}
        cfg["protocol"]["subjects"] = [dict(s, plant={}) for s in cfg["protocol"]["subjects"]]
        cfg["subject"]["plant"] = {}
        f.attrs["config_json"] = json.dumps(cfg)


def as_rig_recording(src: Path, dst: Path) -> Path:
    """A copy of the simulated trial ``src`` written as a rig recording would be (issue 25): root
    attribute ``plant = "rig"``, no /truth, no plant values (:func:`strip`), the command line's
    plant file removed, the protocol's text as it ran (nominal)."""
    import shutil

    import h5py

    shutil.copy(src, dst)
    strip(dst)
    with h5py.File(dst, "r+") as f:
        cfg = json.loads(f.attrs["config_json"])
        if isinstance(cfg.get("command_line"), dict):
            cfg["command_line"]["plant_params"] = []
            cfg["command_line"]["plant"] = "rig"
        f.attrs["config_json"] = json.dumps(cfg)
        f.attrs["plant"] = "rig"
    return dst


def train_bend_factor(true: SimParams, motion: Any, timing: Any, seed: int, cycles: list[int]) -> float:
    """The mean sheath bend the cycles ``cycles`` of a trial simulated with ``seed`` drew (the
    plant draws one per cycle from the trial's seed, subject 0), over the plant's mean bend."""
    from exo_cli.plant.sim.plant import SimElement, SimPlant

    bends = SimPlant([SimElement(true, motion, seed, 0)], timing).bends[0]
    return float(np.mean([bends[c] for c in cycles])) / true.cable.sheath_bend_rad


@dataclass
class Case:
    truth: dict[str, float]
    identified: dict[str, tuple[float, float | None, float | None]]
    inside: dict[str, bool]
    twin_fit: dict[str, float]
    #: the held-out fits of the recording replayed on the true plant (its mean, as a twin is
    #: replayed): the best any twin can reach under the contract's replay
    ceiling_fit: dict[str, float]
    nominal_fit: dict[str, float]
    #: the held-out fits of the recording replayed on the true plant with its sheath bend at the
    #: mean of the bends the training cycles drew (``cable.sheath_bend_cycle_variation``, design/
    #: plant.md +-20 % per cycle): what a twin fitted on those cycles can know of the friction.
    #: Reported beside the ceiling, not judged (the contract's ceiling is the plant's mean)
    sampled_ceiling_fit: dict[str, float]
    #: the training cycles' mean sheath bend over the plant's (1.0: the cycles drew the mean)
    train_bend_factor: float
    rmse_recorded_n: float
    rmse_twin_n: float
    rmse_ceiling_n: float
    wall_s: float
    path: Path
    true_params: SimParams
    twin_params: SimParams
    #: the cycles the fits are measured on (identification's held-out cycles)
    held_out: list[int]


def run_case(protocol_path: Path, out: Path, seed: int, *, cycles: int = 10, refine_nfev: int = 6) -> Case:
    import time

    from exo_cli.protocol import load_protocol
    from exo_cli.run.session import SessionOptions, run_session
    from exo_cli.twin.identify import identify, true_lumped
    from exo_cli.twin.replay import fits, load_recording, mean_plant, rmse_tracking, simulate, wearer_motion

    rng = np.random.default_rng(seed)
    flat = draw_plant(rng)
    overrides = subject_overrides(flat)
    overrides["timing.cycles"] = cycles
    proto = load_protocol(protocol_path, overrides)
    subject = proto.subjects[0]
    true = proto.sim_params[subject.id]
    for key, value in flat.items():  # the plant simulated is the plant drawn
        sec, name = key.split(".")
        if getattr(getattr(true, sec), name) != value:
            raise AssertionError(f"the drawn {key} = {value} did not reach the simulated plant")
    res = run_session(proto, [subject], SessionOptions(out=out, seed=seed, force=True))
    path = res.outcomes[0].path
    strip(path)
    t0 = time.perf_counter()
    ident = identify([path], refine_nfev=refine_nfev)
    wall = time.perf_counter() - t0
    pf = ident.plant_file
    tl = true_lumped(true)
    found: dict[str, tuple[float, float | None, float | None]] = {}
    for name, v in pf.lumped.items():
        if v.ci95_low is not None:
            found[name] = (v.estimate, v.ci95_low, v.ci95_high)
    for key, e in pf.identifiable().items():
        found[key] = (e.estimate, e.ci95_low, e.ci95_high)
    inside = {
        k: bool(lo is not None and hi is not None and lo <= tl[k] <= hi) for k, (_, lo, hi) in found.items() if k in tl
    }
    rec, _ = wearer_motion(load_recording(path))  # the replay's wearer, as the twin's fit had it
    hold = list(pf.fit.cycles)
    train = list(pf.sources[0].cycles_used)
    factor = train_bend_factor(true, subject.motion, proto.body.timing, seed, train)
    sampled = replace(true, cable=replace(true.cable, sheath_bend_rad=factor * true.cable.sheath_bend_rad))
    twin_params = pf.sim_params()
    twin_sim, ceiling_sim, sampled_sim = simulate(rec, [mean_plant(twin_params), mean_plant(true), mean_plant(sampled)])
    return Case(
        truth={k: tl[k] for k in found if k in tl},
        identified=found,
        inside=inside,
        twin_fit=pf.fit.twin,
        ceiling_fit=fits(rec.signals, ceiling_sim.signals, hold),
        nominal_fit=pf.fit.nominal,
        sampled_ceiling_fit=fits(rec.signals, sampled_sim.signals, hold),
        train_bend_factor=factor,
        rmse_recorded_n=rmse_tracking(rec.signals, hold),
        rmse_twin_n=rmse_tracking(twin_sim.signals, hold),
        rmse_ceiling_n=rmse_tracking(ceiling_sim.signals, hold),
        wall_s=wall,
        path=path,
        true_params=true,
        twin_params=twin_params,
        held_out=hold,
    )
