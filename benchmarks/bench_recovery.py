"""Recovery table of issue 12: plants drawn at random across ``design/plant.md``'s ranges (seeded),
each run closed loop for 10 cycles, stripped, identified (``exo_cli.twin.recovery.run_case``).
Prints, per seed, the held-out fit % twin / ceiling / nominal (the ceiling: the recording
replayed on the true plant's mean, the best any twin can reach under the contract's replay), the
tracking RMSE recorded / twin / ceiling, the identification's wall time, and the coverage of the
95 % intervals over the seeds.

``--swap`` adds the diagnosis: the held-out fit of the twin with one group of its parameters set
to the true values (what that group's error costs), and of the true plant with one group set to
the twin's.

Prints figures; it is not a test. Usage:
``python benchmarks/bench_recovery.py [--seeds 11 12 13 14 15] [--cycles 10] [--swap]``
(``--cycles``: a longer trial, so more training and held-out cycles, whose sheath bends
average closer to the plant's mean; the issue's draw is 10).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SIGNALS = ("motor_current", "motor_velocity", "tracking_error", "force")
SHORT = {"motor_current": "current", "motor_velocity": "velocity", "tracking_error": "track err", "force": "force"}
GROUPS: dict[str, tuple[str, ...]] = {
    "transmission": (
        "cable.mu",
        "cable.sheath_bend_rad",
        "motor.gear_efficiency_driving",
        "motor.gear_efficiency_backdriven",
    ),
    "coulomb": ("motor.coulomb_nm",),
    "stiffness": (
        "interface.stiffness_low_n_per_m",
        "interface.stiffening_per_m",
        "interface.stiffness_scale",
        "cable.stiffness_n_per_m",
    ),
    "payout": ("interface.bending_ratio", "interface.cable_per_bend_m_per_rad"),
    "offset": ("cable.pretension_n", "motor.backlash_rad", "cable.initial_slack_m", "cable.stiffness_n_per_m"),
    "damping": ("interface.damping_n_s_per_m",),
    "drive": ("drive.velocity_bandwidth_hz", "drive.can_delay_s", "drive.sensor_delay_s"),
    "load_cell": ("load_cell.lowpass_hz", "load_cell.noise_rms_n"),
    "imu": ("imu.latency_s",),
    "viscous": ("motor.viscous_nm_s_per_rad",),
    "current loop": ("drive.current_bandwidth_hz",),
    "slip distance": ("cable.slip_distance_m",),
    "load-cell range": ("load_cell.full_scale_n",),
}


def swapped(base, donor, keys):  # type: ignore[no-untyped-def]
    """``base`` with the dotted ``keys`` taken from ``donor``."""
    out = base
    for key in keys:
        sec, name = key.split(".")
        out = replace(out, **{sec: replace(getattr(out, sec), **{name: getattr(getattr(donor, sec), name)})})
    return out


def row(label: str, f: dict[str, float]) -> str:
    return f"{label:>22}: " + "  ".join(f"{SHORT[s]} {f[s]:5.1f}" for s in SIGNALS)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13, 14, 15])
    ap.add_argument("--cycles", type=int, default=10, help="cycles per recorded trial (the issue: 10)")
    ap.add_argument("--swap", action="store_true", help="diagnose: swap each parameter group true <-> twin")
    args = ap.parse_args()
    from exo_cli.twin.recovery import run_case
    from exo_cli.twin.replay import fits, load_recording, mean_plant, simulate, wearer_motion

    protocol = ROOT / "protocols" / "stoop-8s.toml"
    cases = []
    with tempfile.TemporaryDirectory() as d:
        for seed in args.seeds:
            t0 = time.perf_counter()
            c = run_case(protocol, Path(d) / f"p{seed}", seed, cycles=args.cycles)
            cases.append(c)
            case_s = time.perf_counter() - t0
            print(f"== seed {seed}, {args.cycles} cycles  (identify {c.wall_s:.1f} s, case {case_s:.1f} s)")
            print("  fit % on the held-out cycles, twin / ceiling / nominal:")
            for s in SIGNALS:
                print(f"    {SHORT[s]:>9}: {c.twin_fit[s]:5.1f} / {c.ceiling_fit[s]:5.1f} / {c.nominal_fit[s]:5.1f}")
            sampled = " / ".join(f"{c.sampled_ceiling_fit[s]:5.1f}" for s in SIGNALS)
            print(
                f"  the true plant at the training cycles' mean sheath bend (x{c.train_bend_factor:.3f} the "
                f"plant's): {sampled}"
            )
            print(
                f"  tracking RMSE recorded {c.rmse_recorded_n:.2f} N, twin {c.rmse_twin_n:.2f} N "
                f"({100 * (c.rmse_twin_n / c.rmse_recorded_n - 1):+.1f} %), ceiling {c.rmse_ceiling_n:.2f} N"
            )
            for k, (v, lo, hi) in c.identified.items():
                if k in c.truth:
                    mark = "ok " if c.inside[k] else "OUT"
                    print(f"    {mark} {k:36s} {v:12.5g} [{lo:12.5g}, {hi:12.5g}]  true {c.truth[k]:12.5g}")
            if args.swap:
                rec, _ = wearer_motion(load_recording(c.path))  # as the twin's and the ceiling's fits
                hold = c.held_out
                twin, true = mean_plant(c.twin_params), mean_plant(c.true_params)
                labels = ["twin", "ceiling"]
                cands = [twin, true]
                for g, keys in GROUPS.items():
                    labels.append(f"twin, true {g}")
                    cands.append(swapped(twin, true, keys))
                for g, keys in GROUPS.items():
                    labels.append(f"true, twin {g}")
                    cands.append(swapped(true, twin, keys))
                sims = simulate(rec, cands)
                for lab, sm in zip(labels, sims, strict=True):
                    print(row(lab, fits(rec.signals, sm.signals, hold)))
    inside: Counter[str] = Counter()
    for c in cases:
        for k, ok in c.inside.items():
            inside[k] += int(ok)
    print(f"== coverage of the 95 % intervals over {len(cases)} seeds (load {os.getloadavg()[0]:.1f}):")
    for k, v in sorted(inside.items()):
        print(f"  {k:36s} {v}/{len(cases)}")


if __name__ == "__main__":
    main()
