"""Why a twin falls short of its ceiling (issue 12): the two causes measured on one recovery seed.

``ceiling_sources.py`` shows what caps the ceiling (the recording replayed on its own true
plant's mean). This script measures what keeps the twin below that ceiling. Both causes are
random processes of the plant that a finite recording samples:

- **the training cycles' sheath bends.** Each cycle's bend is drawn anew
  (``cable.sheath_bend_cycle_variation``, design/plant.md [E] +-20 %). The twin's transmission is
  the mean over the training cycles it saw, and the held-out cycles have their own. The script
  prints exp(mu Theta_c) averaged over the training and over the held-out cycles, each against
  the true mean. It also prints the twin's branch slopes against the truth, and the fit with the
  true transmission put into the twin.
- **the IMU's slowly varying fusion error.** Identification lets the simulated wearer follow the
  gyro-anchored angle (``exo_cli.twin.motion``), so that the error does not bias the fitted values
  (it did while the fits replayed the measured angle: seed 11's held-out velocity fit was 89.7 %,
  90.4 % now). The script
  identifies again with /truth's angle as the replays' motion (which no identification has) and
  replays that twin as ``exo identify`` reports it (gyro-anchored): what is left of the
  error's bias is the difference between the two rows.

It also replays the twin with each value identification holds nominal (``identify.HELD``: the
viscous friction, the IMU latency, the current loop) set to its truth, one at a time, and the
true plant with its bend at the training cycles' mean (what a twin fitted on them can know of the
friction). Issue 25's seeds 205 and 210: the true transmission closed 4.9 and 4.0 of the 5.4 and
4.1 points; no held value closed more than 0.2.

Held-out fit % (design/digital-twin.md) on ``identify.split_cycles``' held-out cycles.
Prints figures; it is not a test. Usage:
``python benchmarks/twin_gap.py [--seeds 11 12] [--cycles 10]``.
"""

from __future__ import annotations

import argparse
import math
import shutil
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SIGNALS = ("motor_current", "motor_velocity", "tracking_error")


def measure(seed: int, cycles: int, out: Path) -> None:
    import h5py
    from ceiling_sources import motion_from_truth  # this folder's (python benchmarks/twin_gap.py)

    from exo_cli.plant.sim.plant import SimElement, SimPlant
    from exo_cli.protocol import load_protocol
    from exo_cli.run.session import SessionOptions, run_session
    from exo_cli.twin import replay as rp
    from exo_cli.twin.identify import identify, split_cycles, true_lumped
    from exo_cli.twin.recovery import draw_plant, strip, subject_overrides

    overrides = subject_overrides(draw_plant(np.random.default_rng(seed)))
    overrides["timing.cycles"] = cycles
    proto = load_protocol(ROOT / "protocols" / "stoop-8s.toml", overrides)
    subject = proto.subjects[0]
    true = proto.sim_params[subject.id]
    path = run_session(proto, [subject], SessionOptions(out=out, seed=seed, force=True)).outcomes[0].path
    with h5py.File(path, "r") as f:
        true_angle = np.asarray(f["truth/trunk_angle"][:], dtype=np.float64)
    stripped = out / "stripped.h5"
    shutil.copy(path, stripped)
    strip(stripped)
    rec = rp.load_recording(stripped)
    split = split_cycles(rec)

    # the bends the trial drew, cycle by cycle (the plant draws them from the trial's seed)
    bends = SimPlant([SimElement(true, subject.motion, seed, 0)], proto.body.timing).bends[0]
    mu, bend = true.cable.mu, true.cable.sheath_bend_rad

    def mean_factor(cs: list[int]) -> float:
        return float(np.mean([math.exp(mu * bends[c]) for c in cs])) / math.exp(mu * bend)

    print(
        f"seed {seed}: exp(mu Theta) per cycle against the true mean, training cycles {split.train}: "
        f"{mean_factor(split.train):.4f}; held-out {split.hold}: {mean_factor(split.hold):.4f}"
    )

    twin = identify([stripped]).plant_file.sim_params()
    tl, wl = true_lumped(true), true_lumped(twin)
    print(
        "  twin / true: transmission_in "
        f"{wl['transmission_in'] / tl['transmission_in']:.4f}, transmission_out "
        f"{wl['transmission_out'] / tl['transmission_out']:.4f}"
    )
    with_true_tx = replace(
        twin,
        cable=replace(twin.cable, mu=true.cable.mu, sheath_bend_rad=true.cable.sheath_bend_rad),
        motor=replace(
            twin.motor,
            gear_efficiency_driving=true.motor.gear_efficiency_driving,
            gear_efficiency_backdriven=true.motor.gear_efficiency_backdriven,
        ),
    )
    with motion_from_truth(true_angle):
        twin_on_truth = identify([stripped]).plant_file.sim_params()
    # each value the identification holds nominal (identify.HELD), set to its truth in the replay
    held = {
        "viscous friction": ("motor", "viscous_nm_s_per_rad"),
        "IMU latency": ("imu", "latency_s"),
        "current loop": ("drive", "current_bandwidth_hz"),
    }
    swaps = {}
    for name, (sec, key) in held.items():
        part = replace(getattr(twin, sec), **{key: getattr(getattr(true, sec), key)})
        swaps[f"twin with the true {name}"] = replace(twin, **{sec: part})
    train_mean = float(np.mean([bends[c] for c in split.train]))
    rows = {
        "twin": twin,
        "twin with the true transmission": with_true_tx,
        **swaps,
        "twin identified on the true angle": twin_on_truth,
        "ceiling (the true plant)": true,
        "true plant at the training cycles' bend": replace(true, cable=replace(true.cable, sheath_bend_rad=train_mean)),
    }
    wearer, motion = rp.wearer_motion(rec)  # as every replay (and the recovery test's) has it
    sims = rp.simulate(wearer, [rp.mean_plant(p) for p in rows.values()])
    print(f"  held-out fit %, the wearer {motion}: {' | '.join(s.replace('motor_', '') for s in SIGNALS)}")
    for name, sm in zip(rows, sims, strict=True):
        f = rp.fits(rec.signals, sm.signals, split.hold)
        print(f"    {name:40s} " + " | ".join(f"{f[s]:5.1f}" for s in SIGNALS), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[11, 12])
    ap.add_argument("--cycles", type=int, default=10)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for seed in args.seeds:
            out = Path(tmp) / str(seed)
            out.mkdir()
            measure(seed, args.cycles, out)


if __name__ == "__main__":
    main()
