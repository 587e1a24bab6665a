"""How the simulated plant's tracking error and hysteresis respond to its physics.

Sweeps one parameter at a time around the bundled protocol (3 subjects, a few cycles each):
the sheath friction mu (so mu*Theta), the CAN transport delay (both ways), the load-cell noise
and a common scale on the PID gains, closed loop and, for mu*Theta, open loop too. Then an error
budget: the pooled RMSE with one effect removed at a time. Every number comes from `exo analyze`'s
own functions (exo_cli.analysis.analyze_files) on the files the runs wrote.

    python benchmarks/plant_sweep.py [--cycles 4]
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path
from typing import Any

from exo_cli.analysis import analyze_files
from exo_cli.protocol import load_protocol
from exo_cli.run.session import SessionOptions, run_session

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"


def run(overrides: dict[str, Any], mode: str, cycles: int, out: Path) -> dict[str, Any]:
    proto = load_protocol(PROTOCOL, overrides=overrides)
    folder = Path(tempfile.mkdtemp(dir=out))
    # the open-loop overshoot must be measured, not stopped: raise the hard limit for this study
    res = run_session(proto, proto.subjects, SessionOptions(mode=mode, cycles=cycles, out=folder))
    doc = analyze_files([o.path for o in res.outcomes])
    pooled = doc["pooled"]
    stopped = sum(o.status != "complete" for o in res.outcomes)
    return {"tracking": pooled["tracking"], "hysteresis": pooled["hysteresis"], "stopped": stopped}


def row(label: str, r: dict[str, Any]) -> str:
    t, h = r["tracking"], r["hysteresis"]
    stop = f"  ({r['stopped']} stopped)" if r["stopped"] else ""
    return (
        f"| {label:>22} | {t['rmse_n']:7.2f} | {100 * t['rmse_n'] / 200:6.2f} | "
        f"{h['loop_area_an_mean']:9.1f} | {h['max_branch_gap_a']:6.3f} | {h['branch_ratio']:5.2f} |{stop}"
    )


HEADER = (
    "| parameter              | RMSE N  | % 200N | loop A*N  | gap A  | ratio |\n"
    "|------------------------|---------|--------|-----------|--------|-------|"
)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cycles", type=int, default=4)
    args = ap.parse_args()
    kp, ki = 1.108, 7.449
    theta_mean = (2.8 + 3.3 + 3.14) / 3  # the subjects' sheath bends, rad
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        lift = {"safety.max_force_n": 600.0, "safety.force_ref_limit_n": 250.0}
        for mode in ("closed-loop", "open-loop"):
            print(f"\n### mu*Theta, {mode}\n{HEADER}")
            for mu in (0.03, 0.06, 0.10, 0.15, 0.20):
                ov = {"plant.cable.mu": mu, **(lift if mode == "open-loop" else {})}
                print(row(f"mu*Theta = {mu * theta_mean:.2f}", run(ov, mode, args.cycles, out)))
        print(f"\n### CAN delay each way, closed-loop\n{HEADER}")
        for d in (0.0005, 0.001, 0.0015, 0.002, 0.003):
            ov = {"plant.drive.can_delay_s": d, "plant.drive.sensor_delay_s": d}
            print(row(f"delay {d * 1e3:.1f} ms", run(ov, "closed-loop", args.cycles, out)))
        print(f"\n### load-cell noise, closed-loop\n{HEADER}")
        for n in (0.1, 0.3, 0.5, 1.0, 2.0):
            print(row(f"noise {n:.1f} N RMS", run({"plant.load_cell.noise_rms_n": n}, "closed-loop", args.cycles, out)))
        print(f"\n### PID gains (kp and ki scaled together), closed-loop\n{HEADER}")
        for s in (0.25, 0.5, 0.75, 1.0, 1.5, 2.0):
            ov = {"controller.pid.kp_rad_s_per_n": kp * s, "controller.pid.ki_rad_s2_per_n": ki * s}
            print(row(f"gains x{s:g}", run(ov, "closed-loop", args.cycles, out)))
        print(f"\n### error budget: one effect removed at a time, closed-loop\n{HEADER}")
        budget = {
            "baseline": {},
            "no motion irregularity": {"subjects.*.motion.irregularity_rad": 0.0},
            "no IMU noise/latency": {
                "plant.imu.angle_noise_rad": 0.0,
                "plant.imu.gyro_noise_density": 0.0,
                "plant.imu.acceleration_noise_rad_s2": 0.0,
                "plant.imu.dynamic_error_rad": 0.0,
                "plant.imu.latency_s": 0.0,
            },
            "no load-cell noise/drift": {"plant.load_cell.noise_rms_n": 0.0, "plant.load_cell.drift_n": 0.0},
            "no load-cell filter": {"plant.load_cell.lowpass_hz": 0.0},
            "no CAN delay": {"plant.drive.can_delay_s": 0.0, "plant.drive.sensor_delay_s": 0.0},
            "no sheath friction": {"plant.cable.mu": 0.0},
            "no backlash, no slack": {"plant.motor.backlash_rad": 0.0, "plant.cable.initial_slack_m": 0.0},
            "linear interface": {
                "plant.interface.stiffening_per_m": 0.0,
                "plant.interface.stiffness_low_n_per_m": 10000.0,
            },
        }
        base = None
        for label, ov in budget.items():
            r = run(ov, "closed-loop", args.cycles, out)
            base = base or r["tracking"]["rmse_n"]
            share = math.sqrt(max(base**2 - r["tracking"]["rmse_n"] ** 2, 0.0))
            print(row(label, r) + (f"  share ~{share:.2f} N" if label != "baseline" else ""))


if __name__ == "__main__":
    main()
