"""Benchmark: ``exo identify`` on one 10-cycle closed-loop trial (target: at most 60 s wall on
2 cores) and ``exo replay`` of it (target: at most 5 s), as subprocesses (start-up and imports
included), against the baseline of simulating the same trial (``exo run-trial``) in the same run,
so that a busy machine shows in the ratio as well as in the seconds.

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
    t0 = time.perf_counter()
    subprocess.run(exo() + args, check=True, capture_output=True)
    return time.perf_counter() - t0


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
        for _ in range(args.repeats):
            base = timed(run)
            ident = timed(["identify", str(trial), "--out", str(out / "p.toml"), "--force"])
            rep = timed(
                ["replay", str(trial), "--plant-params", str(out / "p.toml"), "--out", str(out / "r"), "--force"]
            )
            print(f"run-trial (baseline, 10 cycles, 1 subject): {base:6.1f} s")
            print(
                f"identify                                  : {ident:6.1f} s  "
                f"({ident / base:.1f} x baseline; target 60 s)"
            )
            print(
                f"replay (twin and nominal)                 : {rep:6.1f} s  ({rep / base:.1f} x baseline; target 5 s)"
            )


if __name__ == "__main__":
    main()
