"""Benchmark: ``exo analyze`` over 100 trial files against reading the same datasets with h5py
alone, measured in the same run (issue 3 target: analyze throughput >= 0.5 x h5py alone).

Input: the simulator's files when ``exo run-trial`` is available (one closed-loop session of 3
subjects x 10 cycles, copied to 100 file names: reading a copy costs what reading the original
does), else synthetic trials of the same size (``exo_cli.analysis.synthetic``).

Measured, interleaved, ``--repeats`` times after one warm-up pass (files in the page cache):
- h5py alone: open each file, read the root attributes, the six /signals datasets the analysis
  uses (time, trunk_angle, force_ref, force, motor_current, cycle) and /events, close;
- ``exo_cli.analysis.analyze_files`` (the library function behind ``exo analyze``);
- once, ``exo analyze DIR --json`` in a subprocess (wall time, start-up and imports included);
- with ``--untuned``, the library comparison again in a child process with
  ``EXO_NO_MALLOC_TUNING=1`` (see ``exo_cli/analysis/_alloc.py``).

Prints figures; it is not a test. Usage: ``python benchmarks/bench_analyze.py [--files 100]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHANNELS = ("time", "trunk_angle", "force_ref", "force", "motor_current", "cycle")
ROOT = Path(__file__).resolve().parents[1]


def exo() -> list[str]:
    script = Path(sys.executable).with_name("exo")
    return [str(script)] if script.exists() else [sys.executable, "-m", "exo_cli"]


def make_inputs(folder: Path, n_files: int) -> str:
    """Fill ``folder`` with ``n_files`` trial files; returns where they came from."""
    seed_dir = folder / "_session"
    protocol = ROOT / "protocols" / "stoop-8s.toml"
    source = "synthetic"
    has_run = subprocess.run([*exo(), "run-trial", "--help"], capture_output=True).returncode == 0
    if has_run and protocol.exists():
        res = subprocess.run(
            [*exo(), "run-trial", str(protocol), "--subject", "all", "--out", str(seed_dir), "--quiet"],
            capture_output=True,
            text=True,
        )
        if res.returncode == 0 and list(seed_dir.glob("*.h5")):
            source = "exo run-trial (simulated plant), copied"
    if source == "synthetic":
        from exo_cli.analysis.synthetic import SyntheticSpec, write_synthetic_trial

        seed_dir.mkdir(parents=True, exist_ok=True)
        for k in range(3):
            write_synthetic_trial(seed_dir / f"S{k + 1}.h5", SyntheticSpec(seed=k))
    seeds = sorted(seed_dir.glob("*.h5"))
    data = folder / "trials"
    data.mkdir()
    for k in range(n_files):
        shutil.copyfile(seeds[k % len(seeds)], data / f"trial_{k:03d}.h5")
    return source


def read_h5py(paths: list[Path]) -> int:
    import h5py

    n = 0
    for path in paths:
        with h5py.File(path, "r", locking=False) as f:
            dict(f.attrs)
            g = f["signals"]
            for name in CHANNELS:
                n += g[name][()].size
            f["events"][()]
    return n


def compare(paths: list[Path], repeats: int) -> tuple[list[float], list[float]]:
    from exo_cli.analysis import analyze_files

    read_h5py(paths)  # warm-up: page cache, imports
    analyze_files(paths)
    t_h5, t_an = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        read_h5py(paths)
        t_h5.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        doc = analyze_files(paths)
        t_an.append(time.perf_counter() - t0)
        assert len(doc["files"]) == len(paths), doc["problems"][:1]
    return t_h5, t_an


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--untuned", action="store_true", help="also measure without allocator tuning (in a child process)")
    ap.add_argument("--inner", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.inner:  # child: library comparison only, print the ratio
        paths = sorted(args.inner.glob("*.h5"))
        t_h5, t_an = compare(paths, args.repeats)
        print(f"{min(t_h5):.4f} {min(t_an):.4f}")
        return

    with tempfile.TemporaryDirectory(prefix="exo-bench-analyze-") as tmp:
        folder = Path(tmp)
        t0 = time.perf_counter()
        source = make_inputs(folder, args.files)
        paths = sorted((folder / "trials").glob("*.h5"))
        size_mb = sum(p.stat().st_size for p in paths) / 1e6
        print(f"inputs: {len(paths)} files, {size_mb:.0f} MB, from {source} (made in {time.perf_counter() - t0:.1f} s)")
        t_h5, t_an = compare(paths, args.repeats)
        samples = read_h5py(paths) // len(CHANNELS)
        best_h5, best_an = min(t_h5), min(t_an)
        ratios = [a / b for a, b in zip(t_h5, t_an, strict=True)]
        print(f"samples per channel: {samples} ({samples / len(paths):.0f} per file)")
        print(f"h5py alone (6 datasets + attrs + events): best {best_h5:.3f} s, {len(paths) / best_h5:.0f} files/s")
        print(f"analyze_files (library):                 best {best_an:.3f} s, {len(paths) / best_an:.0f} files/s")
        verdict = "PASS" if best_h5 / best_an >= 0.5 else "FAIL"
        print(
            f"throughput ratio analyze / h5py-alone: {best_h5 / best_an:.2f} (best of "
            f"{args.repeats}), median of pairs {statistics.median(ratios):.2f}, range "
            f"{min(ratios):.2f}-{max(ratios):.2f}; target >= 0.50: {verdict}"
        )

        t0 = time.perf_counter()
        res = subprocess.run([*exo(), "analyze", str(folder / "trials"), "--json"], capture_output=True, text=True)
        t_cli = time.perf_counter() - t0
        ok = "ok" if res.returncode == 0 else f"exit {res.returncode}"
        print(
            f"exo analyze DIR --json (subprocess, once, start-up included): {t_cli:.3f} s "
            f"({ok}); ratio to h5py-alone in-process: {best_h5 / t_cli:.2f}"
        )

        if args.untuned:
            env = dict(os.environ, EXO_NO_MALLOC_TUNING="1")
            out = subprocess.run(
                [sys.executable, __file__, "--inner", str(folder / "trials"), "--repeats", str(args.repeats)],
                capture_output=True,
                text=True,
                env=env,
                check=True,
            ).stdout.split()
            h5, an = float(out[0]), float(out[1])
            print(f"without allocator tuning (child process): h5py {h5:.3f} s, analyze {an:.3f} s, ratio {h5 / an:.2f}")


if __name__ == "__main__":
    main()
