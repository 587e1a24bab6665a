"""`exo run-trial` on the simulated plant, this tree against a baseline revision, in one run.

The issue's figures: the 3-subject session (3 x 10 cycles) and one subject's 10 cycles, with
and without --no-stream, start-up included (a fresh interpreter per run, as a user runs it).
The baseline is another revision of this repository (``git archive REV``, default the commit
before the compiled tick block), run the same way, alternated with this tree, best of
``--repeat``. Wall time and the CPU time of the command (user + system) are both printed: on a
shared machine the wall time carries everyone else's load, the CPU time much less of it.

    python benchmarks/bench_run_trial.py [--baseline REV] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: (label, arguments, simulated seconds: the protocol's 3 s of tare and settling, 8 s a cycle, per
#: subject). The one-cycle run is the control: a process's start-up (Python, numpy, numba's
#: first call and cache loads, h5py, the CLI) with almost no trial, the floor under the others.
CASES = (
    ("3 subjects x 10 cycles", ["--subject", "all"], 3 * 83.0),
    ("1 subject x 10 cycles", ["--subject", "S1"], 83.0),
    ("1 subject x 1 cycle (start-up)", ["--subject", "S1", "--cycles", "1"], 11.0),
)


def run(tree: Path, args: list[str], out: Path) -> tuple[float, float]:
    """(wall s, CPU s) of one `exo run-trial` from ``tree``."""
    shutil.rmtree(out, ignore_errors=True)
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, "-m", "exo_cli", "run-trial", str(tree / "protocols" / "stoop-8s.toml"), "-o", str(out)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([*cmd, *args, "-q"], env=env, check=True, cwd=tree, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--baseline", default="8905928", help="git revision to compare with")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-run-trial-"))
    base = tmp / "baseline"
    base.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", a.baseline], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
    trees = {"baseline": base, "this tree": ROOT}
    for tree in trees.values():  # compile each tree's numba cache once
        run(tree, ["--subject", "S1", "--cycles", "1", "--no-stream"], tmp / "warm")
    print(f"{'case':<42} {'tree':<10} {'wall s':>7} {'CPU s':>7} {'x real (wall)':>14}")
    for label, args, sim_s in CASES:
        for stream in (["--no-stream"], []):
            name = f"{label}{' --no-stream' if stream else ''}"
            best: dict[str, tuple[float, float]] = {}
            for _ in range(a.repeat):
                for key, tree in trees.items():
                    w, c = run(tree, [*args, *stream], tmp / "out")
                    old = best.get(key)
                    best[key] = (min(w, old[0]) if old else w, min(c, old[1]) if old else c)
            for key, (w, c) in best.items():
                print(f"{name:<42} {key:<10} {w:7.2f} {c:7.2f} {sim_s / w:13.0f}x")
            bw, bc = best["baseline"]
            tw, tc = best["this tree"]
            print(f"{'':<42} {'ratio':<10} {bw / tw:6.2f}x {bc / tc:6.2f}x  (baseline / this tree)")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
