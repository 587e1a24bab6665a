"""Peak memory of `exo run-trial` against the trial's length: constant memory means the same
peak RSS for 10, 100 and 450 cycles (issue 11: 450 cycles at most 50 MB above 10).

Each run is a fresh subprocess (`python -m exo_cli run-trial protocols/stoop-8s.toml -s S1
--cycles N -q`) in a temporary folder; its peak RSS is the child's `ru_maxrss` (Linux: KiB),
read with `os.wait4` so that each run is measured alone. A 1-cycle run first loads the numba
cache, so that no run pays for compiling. The 10-cycle run is the baseline of the ratios.

    python benchmarks/bench_memory.py [--cycles 10 100 450]
    PYTHONPATH=/path/to/other/checkout python benchmarks/bench_memory.py   # another version
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def peak_rss_mb(cycles: int, out: Path) -> tuple[float, float, int, int]:
    """(peak RSS in MB, wall s, exit status, bytes written) of one run of `cycles` cycles."""
    args = [
        sys.executable,
        "-m",
        "exo_cli",
        "run-trial",
        str(ROOT / "protocols/stoop-8s.toml"),
        "-s",
        "S1",
        "--cycles",
        str(cycles),
        "--out",
        str(out),
        "-q",
    ]
    t0 = time.perf_counter()
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=out.parent)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode() if proc.stderr else ""
    if proc.returncode != 0:
        print(f"  {cycles} cycles: exit {proc.returncode}: {err.strip()[-300:]}")
    size = sum(p.stat().st_size for p in out.glob("*.h5"))
    return usage.ru_maxrss / 1024.0, wall, proc.returncode, size


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cycles", type=int, nargs="+", default=[10, 100, 450])
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        peak_rss_mb(1, Path(tmp) / "warm")
        rows = []
        for n in args.cycles:
            rss, wall, code, size = peak_rss_mb(n, Path(tmp) / f"c{n}")
            rows.append((n, rss, wall, code, size))
            print(
                f"{n:6d} cycles: peak RSS {rss:7.1f} MB, wall {wall:6.1f} s, exit {code}, file {size / 1e6:.1f} MB",
                flush=True,
            )
    base = rows[0][1]
    print(f"\nbaseline: {rows[0][0]} cycles, {base:.1f} MB (the machine is shared: RSS is steady, wall time is not)")
    for n, rss, *_ in rows[1:]:
        print(f"{n:6d} cycles: {rss - base:+7.1f} MB ({rss / base:.2f}x the baseline)")
    worst = max(rss for _, rss, *_ in rows) - base
    return 0 if worst <= 50.0 and all(r[3] == 0 for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
