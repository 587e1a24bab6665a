"""Benchmark: ``exo plot-figures`` for a 30-cycle session (3 files x 10 cycles), wall time of the
command in a subprocess, start-up included (issue 3 target: <= 10 s).

Input: one closed-loop session from ``exo run-trial`` when available, else synthetic trials of
the same shape. Every registered figure whose inputs are there is drawn (the trial figures and
the model figures; the closed- vs open-loop comparison is skipped: one mode only), in PNG, PDF
and SVG, then once more in PNG only.

Prints figures; it is not a test. Usage: ``python benchmarks/bench_plot.py``.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def exo() -> list[str]:
    script = Path(sys.executable).with_name("exo")
    return [str(script)] if script.exists() else [sys.executable, "-m", "exo_cli"]


def make_session(folder: Path) -> str:
    protocol = ROOT / "protocols" / "stoop-8s.toml"
    if subprocess.run([*exo(), "run-trial", "--help"], capture_output=True).returncode == 0:
        res = subprocess.run(
            [*exo(), "run-trial", str(protocol), "--subject", "all", "--out", str(folder), "--quiet"],
            capture_output=True,
            text=True,
        )
        if res.returncode == 0 and len(list(folder.glob("*.h5"))) == 3:
            return "exo run-trial (simulated plant)"
    from exo_cli.analysis.synthetic import SyntheticSpec, write_synthetic_trial

    for k in range(3):
        write_synthetic_trial(folder / f"S{k + 1}.h5", SyntheticSpec(seed=k, subject=f"S{k + 1}"))
    return "synthetic"


def timed(args: list[str]) -> tuple[float, subprocess.CompletedProcess[str]]:
    t0 = time.perf_counter()
    res = subprocess.run(args, capture_output=True, text=True)
    return time.perf_counter() - t0, res


def main() -> None:
    with tempfile.TemporaryDirectory(prefix="exo-bench-plot-") as tmp:
        trials = Path(tmp) / "trials"
        trials.mkdir()
        source = make_session(trials)
        print(f"input: 3 files x 10 cycles from {source}")
        for fmt in ("png,pdf,svg", "png"):
            out = Path(tmp) / f"figs-{fmt.replace(',', '-')}"
            seconds, res = timed([*exo(), "plot-figures", str(trials), "--out", str(out), "--format", fmt])
            written = sorted(p.name for p in out.glob("*.*")) if out.exists() else []
            status = "ok" if res.returncode == 0 else f"exit {res.returncode}: {res.stderr}"
            verdict = "PASS" if seconds <= 10.0 else "FAIL"
            print(
                f"plot-figures --format {fmt}: {seconds:.2f} s for {len(written)} files "
                f"({len({Path(w).stem for w in written})} figures), {status}; "
                f"target <= 10 s: {verdict}"
            )


if __name__ == "__main__":
    main()
