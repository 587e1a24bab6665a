"""Long trial: an hour of stoop lifting on the simulated plant, with and without re-zeroing rests
(issue 11). Runs ``exo run-trial protocols/stoop-8s.toml --subject all --cycles N`` twice: as the
protocol says (no rests), and with ``--set timing.block_cycles=B --set timing.rest_s=R`` (a
standing rest after every block of B cycles, the load cell re-zeroed with the drive disabled).
Checks exit 0 and status ``complete`` for every subject, then prints, per block of B cycles and
pooled over the subjects (in-cycle samples only, as ``exo analyze`` does):

- ``rmse_n``: measured force against ``/signals/force_ref`` (the reference the loop tracks: the
  eq. 14 impedance law held at least at ``controller.pid.min_tension_n``), the analysis' number;
- ``rmse_eq14_n``: measured force against eq. 14 alone (no tension floor), recomputed from the
  recorded trunk angle and rate;
- ``true_rmse_n``: the true exo-end tension (``/truth/tension_exo``) against ``force_ref``:
  what the wearer gets, which the load-cell zero drift biases and the loop cannot see;
- ``lc_error_n``: mean load-cell error (measured - true) over the block: the zero drift left
  after the tare (and the re-zeros).

It is not a test (an hour of simulated time takes minutes). Usage:
``python benchmarks/long_trial.py [--cycles 450] [--block 50] [--rest-s 10] [--out DIR]
[--analyse-only] [--set KEY=VALUE ...]`` (``--set plant.load_cell.drift_n=2.5``: every
subject's load cell at the drift model's worst case instead of its per-subject draw).
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np

PROTOCOL = Path(__file__).resolve().parent.parent / "protocols" / "stoop-8s.toml"
SUBJECTS = ("S1", "S2", "S3")


def run(out: Path, cycles: int, sets: list[str]) -> float:
    cmd = ["exo", "run-trial", str(PROTOCOL), "--subject", "all", "--cycles", str(cycles), "-o", str(out), "-q"]
    cmd += ["--force"]
    for s in sets:
        cmd += ["--set", s]
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    print(f"$ {' '.join(cmd)}\n  exit {res.returncode}, {wall:.0f} s wall")
    for line in (res.stdout + res.stderr).strip().splitlines()[-4:]:
        print("  " + line)
    if res.returncode != 0:
        sys.exit(f"run failed with exit {res.returncode}")
    return wall


def block_table(out: Path, block: int) -> list[dict[str, float]]:
    sums: dict[int, dict[str, float]] = {}
    for sid in SUBJECTS:
        path = next(out.glob(f"*_{sid}_closed-loop_*.h5"))
        with h5py.File(path, "r") as f:
            status = f.attrs["status"]
            if isinstance(status, bytes):
                status = status.decode()
            if status != "complete":
                sys.exit(f"{path}: status {status}, not complete")
            sig, truth = f["signals"], f["truth"]
            cycle = sig["cycle"][:]
            n = cycle.size
            step = 600_000
            for a in range(0, n, step):
                c = cycle[a : a + step]
                inside = c >= 0
                if not inside.any():
                    continue
                ref = sig["force_ref"][a : a + step][inside]
                force = sig["force"][a : a + step][inside]
                true = truth["tension_exo"][a : a + step][inside]
                th = sig["trunk_angle"][a : a + step][inside]
                thd = sig["trunk_velocity"][a : a + step][inside]
                eq14 = np.clip(200.0 * np.sin(th) + 20.0 * thd, 0.0, 250.0)
                blk = c[inside] // block
                for bk in np.unique(blk):
                    m = blk == bk
                    acc = sums.setdefault(int(bk), dict.fromkeys(("n", "e2", "q2", "t2", "lc"), 0.0))
                    acc["n"] += m.sum()
                    acc["e2"] += np.sum((force[m] - ref[m]) ** 2)
                    acc["q2"] += np.sum((force[m] - eq14[m]) ** 2)
                    acc["t2"] += np.sum((true[m] - ref[m]) ** 2)
                    acc["lc"] += np.sum(force[m] - true[m])
    rows = []
    for bk in sorted(sums):
        acc = sums[bk]
        rows.append(
            {
                "block": bk,
                "rmse_n": math.sqrt(acc["e2"] / acc["n"]),
                "rmse_eq14_n": math.sqrt(acc["q2"] / acc["n"]),
                "true_rmse_n": math.sqrt(acc["t2"] / acc["n"]),
                "lc_error_n": acc["lc"] / acc["n"],
            }
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=450)
    ap.add_argument("--block", type=int, default=50)
    ap.add_argument("--rest-s", type=float, default=10.0)
    ap.add_argument("--out", type=Path, default=Path("/tmp/exo-long-trial"))
    ap.add_argument("--analyse-only", action="store_true", help="only read the files of an earlier run")
    ap.add_argument(
        "--set", dest="sets", action="append", default=[], help="extra protocol override for both runs, KEY=VALUE"
    )
    args = ap.parse_args()
    configs = {
        "no rests (protocol as written)": (args.out / "plain", list(args.sets)),
        f"rests of {args.rest_s:g} s after every {args.block} cycles, load cell re-zeroed": (
            args.out / "rests",
            [*args.sets, f"timing.block_cycles={args.block}", f"timing.rest_s={args.rest_s:g}"],
        ),
    }
    tables = {}
    for name, (out, sets) in configs.items():
        if not args.analyse_only:
            run(out, args.cycles, sets)
        tables[name] = block_table(out, args.block)
    for name, rows in tables.items():
        print(f"\n{name}: 3 subjects, pooled, per block of {args.block} cycles")
        print(f"{'cycles':>10} {'rmse_n':>8} {'rmse_eq14_n':>12} {'true_rmse_n':>12} {'lc_error_n':>11}")
        for r in rows:
            lo = r["block"] * args.block
            print(
                f"{lo:>4}-{lo + args.block - 1:<5} {r['rmse_n']:8.2f} {r['rmse_eq14_n']:12.2f} "
                f"{r['true_rmse_n']:12.2f} {r['lc_error_n']:+11.2f}"
            )


if __name__ == "__main__":
    main()
