"""What the EMG costs (issue #27): the simulated subject's EMG in ``exo run-trial`` (the
protocol with its [emg] montage against the same protocol without it) and ``exo analyze`` of a
10-cycle trial with 4 EMG channels at 2 kHz against the same file without its /streams. Whole
commands in subprocesses, alternated A B A B ..., the median wall time of each, the ratio
printed beside the A/A spread (the ratio of the two halves of A's runs).

    python benchmarks/bench_emg.py [--runs 5] [--cycles 10]
"""

from __future__ import annotations

import argparse
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py

ROOT = Path(__file__).resolve().parents[1]
STOOP = ROOT / "protocols" / "stoop-8s.toml"


def _exo(*args: str) -> tuple[float, float]:
    """(wall s, CPU s of the child: user + system) of one command."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "exo_cli", *args], check=True, capture_output=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def _without_emg(text: str) -> str:
    """The protocol's text without its [emg] tables (up to the next top-level table)."""
    return re.sub(r"\n\[emg\]\n.*?(?=\n\[plant\])", "\n", text, flags=re.S)


def _ab(a: list[str], b: list[str], runs: int) -> str:
    """Alternated runs of A and B: medians of wall and CPU time, their ratios A/B, and the A/A
    spread (median of A's first half over its second half)."""
    ta, tb = [], []
    for _ in range(runs):
        ta.append(_exo(*a))
        tb.append(_exo(*b))
    out = []
    for i, what in ((0, "wall"), (1, "CPU")):
        xa, xb = [t[i] for t in ta], [t[i] for t in tb]
        half = len(xa) // 2 or 1
        aa = statistics.median(xa[:half]) / statistics.median(xa[half:] or xa)
        ma, mb = statistics.median(xa), statistics.median(xb)
        out.append(f"{what} {ma:.2f} s vs {mb:.2f} s, ratio {ma / mb:.3f} (A/A {aa:.3f})")
    return "; ".join(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--cycles", type=int, default=10)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        bare = d / "stoop-noemg.toml"
        bare.write_text(_without_emg(STOOP.read_text()))
        common = ["run-trial", "-s", "S1", "-q", "--no-stream", "--force", "--cycles", str(args.cycles)]
        res = _ab([*common, str(STOOP), "-o", str(d / "emg")], [*common, str(bare), "-o", str(d / "bare")], args.runs)
        print(f"run-trial S1, {args.cycles} cycles, with EMG vs without (target <= 1.15): {res}")
        trial = next((d / "emg").glob("*.h5"))
        plain = d / "plain.h5"
        shutil.copy(trial, plain)
        with h5py.File(plain, "r+") as f:
            del f["streams"]
            del f["truth/emg_activation"]
        res = _ab(["analyze", str(trial), "--json"], ["analyze", str(plain), "--json"], args.runs)
        print(f"analyze, {args.cycles} cycles, 4 EMG channels at 2 kHz vs without EMG (target <= 2): {res}")


if __name__ == "__main__":
    main()
