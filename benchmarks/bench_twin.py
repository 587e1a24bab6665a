"""Benchmark: ``exo identify`` on one 10-cycle closed-loop trial (target: at most 60 s wall on
2 cores), ``exo replay`` of it (target: at most 5 s) and ``exo tune --plant-params TWIN
--protocol P --out TUNED`` with its checking replays (the recorded trial's window on the twin at
its estimate and the ends of its intervals, both gain sets, one batch; target: at most 30 s), as
subprocesses (start-up and imports included), against the baseline of simulating the same trial
(``exo run-trial``) in the same run, so that a busy machine shows in the ratio as well as in the
seconds. The CPU seconds (user + system of the child) are printed beside the wall time: on a
shared machine the wall time is the other processes' too.

Prints figures; it is not a test. Usage: ``python benchmarks/bench_twin.py [--repeats 1]``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def exo() -> list[str]:
    script = Path(sys.executable).with_name("exo")
    return [str(script)] if script.exists() else [sys.executable, "-m", "exo_cli"]


def timed(args: list[str]) -> float:
    return timed_cpu(args)[0]


def timed_cpu(args: list[str]) -> tuple[float, float]:
    """Wall seconds and the child's CPU seconds (user + system) of one ``exo`` command."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(exo() + args, check=True, capture_output=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        out = Path(d)
        protocol = str(ROOT / "protocols" / "stoop-8s.toml")
        run = ["run-trial", protocol, "--subject", "S1", "--cycles", "10", "--out", str(out / "t"), "--force"]
        timed(run)  # warm-up: numba caches
        trial = next((out / "t").glob("*.h5"))
        plant = str(out / "t" / "p.toml")  # beside its source: exo tune's check replays that trial
        for _ in range(args.repeats):
            base, base_cpu = timed_cpu(run)
            ident, ident_cpu = timed_cpu(["identify", str(trial), "--out", plant, "--force"])
            rep, rep_cpu = timed_cpu(
                ["replay", str(trial), "--plant-params", plant, "--out", str(out / "r"), "--force"]
            )
            tuned = str(out / "tuned.toml")
            tune_args = ["tune", "--plant-params", plant, "--protocol", protocol, "--out", tuned]
            tune, tune_cpu = timed_cpu([*tune_args, "--force", "--write-even-if-worse"])
            rows = (
                ("run-trial (baseline, 10 cycles, 1 subject)", base, base_cpu, ""),
                ("identify", ident, ident_cpu, "target 60 s"),
                ("replay (twin and nominal)", rep, rep_cpu, "target 5 s"),
                ("tune with its checking replays", tune, tune_cpu, "target 30 s"),
            )
            for name, wall, cpu, target in rows:
                ratio = "" if not target else f"  ({wall / base:.1f} x baseline; {target})"
                print(f"{name:43s}: {wall:6.1f} s wall, {cpu:6.1f} s CPU{ratio}")


if __name__ == "__main__":
    main()
