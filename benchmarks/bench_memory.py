"""Peak memory of `exo run-trial` against the trial's length: constant memory means the same
peak RSS for 10, 100 and 450 cycles (issue 11: 450 cycles at most 50 MB above 10).

Each run is a fresh subprocess (`python -m exo_cli run-trial protocols/stoop-8s.toml -s S1
--cycles N -q`) in a temporary folder; its peak RSS is the child's `ru_maxrss` (Linux: KiB),
read with `os.wait4` so that each run is measured alone. A 1-cycle run first loads the numba
cache, so that no run pays for compiling. The 10-cycle run is the baseline of the ratios.

    python benchmarks/bench_memory.py [--cycles 10 100 450] [--no-drift]
    python benchmarks/bench_memory.py --interrupt-after 60 [--out DIR]   # --cycles 100000, Ctrl-C
    PYTHONPATH=/path/to/other/checkout python benchmarks/bench_memory.py   # another version
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


PROTOCOL = ROOT / "protocols/stoop-8s.toml"


def no_drift_protocol(folder: Path) -> Path:
    """The protocol with the simulated load cell's zero drift off (``--no-drift``): with the
    linear drift model of issue 11, an hour-long trial stops at t = 1083 s (a false load-cell
    fault), which would measure a shorter run."""
    text = PROTOCOL.read_text(encoding="utf-8").replace("[plant]\n", "[plant]\nload_cell.drift_n = 0.0\n", 1)
    path = folder / "stoop-8s-no-drift.toml"
    path.write_text(text, encoding="utf-8")
    return path


def run_trial_args(protocol: Path, cycles: int, out: Path) -> list[str]:
    """The measured command: `exo run-trial PROTOCOL -s S1 --cycles N --out OUT -q`."""
    cmd = ["run-trial", str(protocol), "-s", "S1", "--cycles", str(cycles), "--out", str(out), "-q"]
    return [sys.executable, "-m", "exo_cli", *cmd]


def peak_rss_mb(cycles: int, out: Path, protocol: Path = PROTOCOL) -> tuple[float, float, int, int]:
    """(peak RSS in MB, wall s, exit status, bytes written) of one run of `cycles` cycles."""
    args = run_trial_args(protocol, cycles, out)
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


def interrupted_day(seconds: float, out: Path, protocol: Path) -> int:
    """`--cycles 100000` (9.6 days of lifting), stopped with SIGINT (Ctrl-C) after ``seconds``."""
    args = run_trial_args(protocol, 100000, out)
    out.parent.mkdir(parents=True, exist_ok=True)
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=out.parent)
    time.sleep(seconds)
    if proc.poll() is not None:
        err = proc.stderr.read().decode()[-400:] if proc.stderr else ""
        print(f"--cycles 100000 ended by itself: exit {proc.returncode}: {err}")
        return 1
    with open(f"/proc/{proc.pid}/status") as f:
        hwm = next(line for line in f if line.startswith("VmHWM"))
    proc.send_signal(signal.SIGINT)
    _, status, usage = os.wait4(proc.pid, 0)
    code = os.waitstatus_to_exitcode(status)
    out_text = proc.stdout.read().decode() if proc.stdout else ""
    print(
        f"--cycles 100000, SIGINT after {seconds:g} s: exit {code}, peak RSS {usage.ru_maxrss / 1024:.1f} MB "
        f"(just before the signal: {hwm.split(':')[1].strip()})"
    )
    print("  " + out_text.strip().replace("\n", "\n  "))
    import h5py

    for path in out.glob("*.h5"):
        with h5py.File(path, "r") as h:
            print(
                f"  {path.name}: status {h.attrs['status']!s} ({h.attrs['abort_reason']!s}), "
                f"{h['signals/time'].shape[0]} samples, {path.stat().st_size / 1e6:.1f} MB"
            )
    return 0 if code == 130 else 1


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cycles", type=int, nargs="+", default=[10, 100, 450])
    ap.add_argument("--no-drift", action="store_true", help="the simulated load cell without zero drift")
    ap.add_argument("--interrupt-after", type=float, help="run --cycles 100000 and stop it with SIGINT after S s")
    ap.add_argument("--out", type=Path, help="with --interrupt-after: the output folder (default: a temporary one)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        protocol = no_drift_protocol(Path(tmp)) if args.no_drift else PROTOCOL
        if args.interrupt_after is not None:
            return interrupted_day(args.interrupt_after, args.out or Path(tmp) / "day", protocol)
        peak_rss_mb(1, Path(tmp) / "warm", protocol)
        rows = []
        for n in args.cycles:
            rss, wall, code, size = peak_rss_mb(n, Path(tmp) / f"c{n}", protocol)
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
