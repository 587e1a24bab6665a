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


def _exo(*args: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "exo_cli", *args], check=True, capture_output=True)
    return time.perf_counter() - t0


def _without_emg(text: str) -> str:
    """The protocol's text without its [emg] tables (up to the next top-level table)."""
    return re.sub(r"\n\[emg\]\n.*?(?=\n\[plant\])", "\n", text, flags=re.S)


def _ab(a: list[str], b: list[str], runs: int) -> tuple[float, float, float]:
    ta, tb = [], []
    for _ in range(runs):
        ta.append(_exo(*a))
        tb.append(_exo(*b))
    ma, mb = statistics.median(ta), statistics.median(tb)
    half = len(ta) // 2 or 1
    aa = statistics.median(ta[:half]) / statistics.median(ta[half:] or ta)
    return ma, mb, aa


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
        m_emg, m_bare, aa = _ab(
            [*common, str(STOOP), "-o", str(d / "emg")], [*common, str(bare), "-o", str(d / "bare")], args.runs
        )
        print(
            f"run-trial S1, {args.cycles} cycles: with EMG {m_emg:.2f} s, without {m_bare:.2f} s, "
            f"ratio {m_emg / m_bare:.3f} (A/A spread {aa:.3f}; target <= 1.15)"
        )
        trial = next((d / "emg").glob("*.h5"))
        plain = d / "plain.h5"
        shutil.copy(trial, plain)
        with h5py.File(plain, "r+") as f:
            del f["streams"]
            del f["truth/emg_activation"]
        m_emg, m_bare, aa = _ab(["analyze", str(trial), "--json"], ["analyze", str(plain), "--json"], args.runs)
        print(
            f"analyze, {args.cycles} cycles, 4 EMG channels at 2 kHz: {m_emg:.2f} s, without EMG {m_bare:.2f} s, "
            f"ratio {m_emg / m_bare:.3f} (A/A spread {aa:.3f}; target <= 2)"
        )


if __name__ == "__main__":
    main()
