"""Benchmark: ``exo import`` of a 10-cycle MAT file (issue 16 target: at most 2 s), against
``scipy.io.loadmat`` of the same file alone, measured in the same run.

Input: a 10-cycle closed-loop trial of the simulated plant (``exo_cli.run.session``; 82 000
samples at 1 kHz, /truth included), exported with ``exo export --format mat --with-map`` (MAT
v5, and v7.3 for comparison), and as CSV.

Measured, interleaved, ``--repeats`` times after one warm-up (files in the page cache):
- baseline: ``scipy.io.loadmat`` of the whole MAT v5 file, and of its ``signals`` struct only
  (what the importer reads);
- ``exo_cli.io.importer.import_recording`` in this process (the library behind ``exo import``);
- ``exo import`` in a subprocess (wall time: interpreter start-up and imports included; this
  is the figure the 2 s target is about);
- the same for the MAT v7.3 and the CSV export, for comparison.

Prints figures; it is not a test. Usage: ``python benchmarks/bench_io.py [--repeats 5]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def exo() -> list[str]:
    script = Path(sys.executable).with_name("exo")
    return [str(script)] if script.exists() else [sys.executable, "-m", "exo_cli"]


def make_trial(folder: Path, cycles: int) -> Path:
    from exo_cli.protocol import load_protocol
    from exo_cli.run.session import SessionOptions, run_session

    proto = load_protocol(ROOT / "protocols" / "stoop-8s.toml")
    res = run_session(proto, [proto.subject("S1")], SessionOptions(cycles=cycles, out=folder, seed=0))
    return res.outcomes[0].path


def timed(fn: Callable[[], object]) -> tuple[float, float]:
    """Wall time, and CPU time (user + system) of any child processes it ran."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    fn()
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--cycles", type=int, default=10)
    args = ap.parse_args()

    import scipy.io

    from exo_cli.io.exporter import export_trial
    from exo_cli.io.importer import import_recording

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        trial = make_trial(d / "sim", args.cycles)
        mat5, mat73, csv = d / "t5.mat", d / "t73.mat", d / "csv"
        export_trial(trial, "mat", mat5, mat_version="5", with_map=True)
        export_trial(trial, "mat", mat73, mat_version="7.3", with_map=True)
        export_trial(trial, "csv", csv, with_map=True)
        inputs = {
            "MAT v5": (mat5, d / "t5.map.toml"),
            "MAT v7.3": (mat73, d / "t73.map.toml"),
            "CSV": (csv / "signals.csv", csv / "import_map.toml"),
        }
        sizes = {k: v[0].stat().st_size / 1e6 for k, v in inputs.items()}
        out = d / "out.h5"

        def lib(kind: str) -> Callable[[], object]:
            src, mp = inputs[kind]
            return lambda: import_recording(src, mp, out, force=True)

        def cli(kind: str) -> Callable[[], object]:
            src, mp = inputs[kind]
            argv = [*exo(), "import", str(src), "--map", str(mp), "--out", str(out), "--force", "-q"]
            return lambda: subprocess.run(argv, check=True)

        runs: dict[str, Callable[[], object]] = {
            "scipy.io.loadmat, whole file (baseline)": lambda: scipy.io.loadmat(mat5),
            "scipy.io.loadmat, signals only (baseline)": lambda: scipy.io.loadmat(
                mat5, variable_names=["signals"], simplify_cells=True
            ),
            "import_recording, MAT v5 (in process)": lib("MAT v5"),
            "exo import, MAT v5 (subprocess, wall)": cli("MAT v5"),
            "import_recording, MAT v7.3 (in process)": lib("MAT v7.3"),
            "exo import, MAT v7.3 (subprocess, wall)": cli("MAT v7.3"),
            "import_recording, CSV (in process)": lib("CSV"),
            "exo import, CSV (subprocess, wall)": cli("CSV"),
            "exo --help (subprocess, wall: start-up alone)": lambda: subprocess.run(
                [*exo(), "--help"], check=True, capture_output=True
            ),
        }
        for fn in runs.values():  # warm-up: page cache, imports, numba cache
            fn()
        times: dict[str, list[float]] = {k: [] for k in runs}
        cpu: dict[str, list[float]] = {k: [] for k in runs}
        for _ in range(args.repeats):
            for name, fn in runs.items():
                wall, child_cpu = timed(fn)
                times[name].append(wall)
                cpu[name].append(child_cpu)

    med = {k: statistics.median(v) for k, v in times.items()}
    med_cpu = {k: statistics.median(v) for k, v in cpu.items()}
    base = med["scipy.io.loadmat, whole file (baseline)"]
    print(f"{args.cycles}-cycle simulated trial; files: " + ", ".join(f"{k} {v:.1f} MB" for k, v in sizes.items()))
    load = os.getloadavg()[0]
    print(f"median of {args.repeats} interleaved runs; load average {load:.1f} on {os.cpu_count()} cores (noisy)")
    print("ratio to the loadmat baseline; for subprocesses also their CPU time (less sensitive to a busy machine)")
    for name, value in med.items():
        extra = f"   child CPU {med_cpu[name] * 1e3:7.1f} ms" if "subprocess" in name else ""
        print(f"  {name:48s} {value * 1e3:8.1f} ms  {value / base:6.2f} x{extra}")
    key = "exo import, MAT v5 (subprocess, wall)"
    target = med[key]
    verdict = "met" if target <= 2.0 else "NOT met"
    print(
        f"target: exo import of a {args.cycles}-cycle MAT file in at most 2 s: {target:.2f} s wall "
        f"({verdict}), {med_cpu[key]:.2f} s CPU"
    )


if __name__ == "__main__":
    main()
