"""Sweep throughput against ``exo run-trial``, measured in the same run (issue 7).

A 1000-variant sweep of one 8 s stoop cycle of the bundled protocol (``protocols/stoop-8s.toml``
with ``timing.cycles = 1``: 11 s of simulated trial each, with the standing lead-in and
lead-out): 500 random points (sheath friction mu, a PID gain scale, the IMU latency) x 2
subjects, run as the command ``exo sweep`` in a subprocess (start-up, process pool, Parquet
parts and the final table included). The baseline is the command ``exo run-trial`` of the same
protocol, one subject, one cycle, in a subprocess, a few times; its mean wall time is
extrapolated to 1000 trials. Throughput is simulated trial-seconds per wall-second.

Targets: at least 20 x the throughput of run-trial, and at most 60 s of wall time for the
1000-variant sweep on a 2-core machine. ``--single-core`` also runs the sweep with
``--workers 1`` (the gain of batching alone, without the second core). ``--cycles 10``: the
10-cycle trial (83 s simulated) instead of one cycle. The sweep's CPU time (every process of the
command, start-up included) gives variants per CPU-second and x real time per core; ``--keep
TABLE`` keeps the sweep's table (to compare two trees' tables column by column); ``--trials 0``
skips run-trial.

    python benchmarks/bench_sweep.py [--trials 5] [--single-core] [--cycles 1] [--keep TABLE]
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"
EXO = [sys.executable, "-m", "exo_cli"]

SPEC = """
name = "bench-1000"
protocol = "{protocol}"
cycles = {cycles}
subjects = ["S1", "S2"]
replicates = 1

[sampling]
samples = 500
seed = 11

[[parameters]]
path = "plant.cable.mu"
distribution = "uniform"
low = 0.05
high = 0.2

[[parameters]]
name = "pid_gain_scale"
scale = ["controller.pid.kp_rad_s_per_n", "controller.pid.ki_rad_s2_per_n"]
distribution = "log-uniform"
low = 0.5
high = 2.0

[[parameters]]
path = "plant.imu.latency_s"
distribution = "uniform"
low = 0.005
high = 0.015
"""


def children_cpu() -> float:
    """CPU seconds (user and system) of every waited-for child process so far."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=5, help="run-trial calls to average (default 5)")
    ap.add_argument("--single-core", action="store_true", help="also time the sweep on one process")
    ap.add_argument("--cycles", type=int, default=1, help="stoop cycles per trial (default 1)")
    ap.add_argument("--keep", type=Path, default=None, help="copy the sweep's table here")
    args = ap.parse_args()

    from exo_cli.protocol import load_protocol
    from exo_cli.sweep.plan import load_plan

    trial_s = load_protocol(PROTOCOL, overrides={"timing.cycles": args.cycles}).body.timing.duration_s
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        spec = d / "bench.toml"
        spec.write_text(SPEC.format(protocol=PROTOCOL.as_posix(), cycles=args.cycles), encoding="utf-8")
        plan = load_plan(spec)
        n = len(plan.runs)
        assert n == 1000 and plan.simulated_s == n * trial_s

        # warm the numba cache once, so that neither measurement pays a compile
        subprocess.run(
            [*EXO, "run-trial", str(PROTOCOL), "--cycles", "1", "-s", "S1", "--out", str(d / "warm"), "--quiet"],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        walls = []
        for k in range(args.trials):
            out = d / f"rt{k}"
            walls.append(
                timed(
                    [
                        *EXO,
                        "run-trial",
                        str(PROTOCOL),
                        "--cycles",
                        str(args.cycles),
                        "-s",
                        ["S1", "S2"][k % 2],
                        "--seed",
                        str(k),
                        "--out",
                        str(out),
                        "--quiet",
                    ]
                )
            )
            shutil.rmtree(out)
        rt_wall = sum(walls) / len(walls) if walls else math.nan
        rt_rate = trial_s / rt_wall

        cpu0 = children_cpu()
        sweep_wall = timed([*EXO, "sweep", str(spec), "--out", str(d / "sweep.parquet"), "--quiet"])
        sweep_cpu = children_cpu() - cpu0
        sweep_rate = plan.simulated_s / sweep_wall
        if args.keep is not None:
            shutil.copyfile(d / "sweep.parquet", args.keep)
        single = None
        if args.single_core:
            single = timed([*EXO, "sweep", str(spec), "--out", str(d / "one.parquet"), "--quiet", "--workers", "1"])

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(
        f"machine: {cores} cores; protocol {PROTOCOL.name}, timing.cycles = {args.cycles}: "
        f"{trial_s:g} s simulated per trial"
    )
    if walls:
        print(
            f"exo run-trial (1 trial per call, {args.trials} calls): {rt_wall:.2f} s per call "
            f"(min {min(walls):.2f}, max {max(walls):.2f}) -> {rt_rate:.1f} simulated trial-s per wall-s; "
            f"{n} trials would take {n * rt_wall:.0f} s"
        )
    print(
        f"exo sweep, {n} variants in {len(plan.batches)} batches of {plan.batch_size} on all cores: "
        f"{sweep_wall:.1f} s wall -> {sweep_rate:.0f} simulated trial-s per wall-s "
        f"({1e3 * sweep_wall / n:.1f} ms per trial)"
    )
    print(
        f"  CPU (every process, start-up included): {sweep_cpu:.1f} s -> {n / sweep_cpu:.2f} variants per CPU-second, "
        f"{plan.simulated_s / sweep_cpu:.0f}x real time per core"
    )
    if walls:
        print(
            f"throughput ratio sweep / run-trial: {sweep_rate / rt_rate:.0f} x   (target >= 20 x: "
            f"{'met' if sweep_rate / rt_rate >= 20 else 'NOT met'})"
        )
    print(
        f"1000-variant sweep wall time: {sweep_wall:.1f} s   (target <= 60 s: "
        f"{'met' if sweep_wall <= 60 else 'NOT met'})"
    )
    if single is not None:
        print(
            f"the same sweep with --workers 1: {single:.1f} s -> ratio {plan.simulated_s / single / rt_rate:.0f} x "
            "on one core (batching alone)"
        )


if __name__ == "__main__":
    main()
