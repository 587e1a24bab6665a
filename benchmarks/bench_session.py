"""Speed of the simulated session and of the command line's start-up.

1. The paper's 3-subject, 30-cycle session (3 x 80 s = 240 s at 1 kHz plus the standing
   periods) simulated and written, in process after the kernels are loaded, and as a whole
   `exo run-trial` command. Target: <= 3 s of wall time (80 x real time or better). Baseline
   measured in the same run: writing the same datasets to HDF5 with h5py alone.
2. `exo --help`. Target: <= 0.3 s. Baseline: the bare interpreter (`python -c pass`).

    python benchmarks/bench_session.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"


def best(fn, repeat: int) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from exo_cli.protocol import load_protocol
    from exo_cli.run.loop import warm_up
    from exo_cli.run.session import SessionOptions, run_session

    proto = load_protocol(PROTOCOL)
    warm_up()
    tmp = Path(tempfile.mkdtemp())
    sim_s = len(proto.subjects) * proto.body.timing.duration_s
    in_cycles_s = len(proto.subjects) * proto.body.timing.cycles * proto.body.timing.cycle_s
    res = {}

    def session() -> None:
        res["r"] = run_session(proto, proto.subjects, SessionOptions(out=tmp / "s", force=True))

    t_session = best(session, args.repeat)
    n = int(res["r"].outcomes[0].rows)

    def h5_only() -> None:
        for b in range(3):
            with h5py.File(tmp / f"raw{b}.h5", "w") as f:
                for i in range(20):
                    f.create_dataset(f"d{i}", data=np.zeros(n), chunks=(4096,), maxshape=(None,))

    t_h5 = best(h5_only, args.repeat)
    exo = shutil.which("exo") or sys.exit("exo is not on PATH")

    def cli() -> None:
        subprocess.run(
            [exo, "run-trial", str(PROTOCOL), "--subject", "all", "--out", str(tmp / "c"), "--force", "-q"],
            check=True,
            capture_output=True,
        )

    t_cli = best(cli, args.repeat)
    t_help = best(lambda: subprocess.run([exo, "--help"], check=True, capture_output=True), args.repeat + 2)
    t_py = best(lambda: subprocess.run([sys.executable, "-c", "pass"], check=True), args.repeat + 2)
    print(f"session: 3 subjects x 10 cycles = {in_cycles_s:.0f} s of cycles ({sim_s:.0f} s with standing), 1 kHz")
    print(
        f"  simulated + written, in process : {t_session:6.3f} s  = {sim_s / t_session:6.0f} x real time"
        "  (target <= 3 s)"
    )
    print(f"  whole `exo run-trial` command   : {t_cli:6.3f} s  = {sim_s / t_cli:6.0f} x real time")
    print(
        f"  baseline, h5py writing the same datasets alone: {t_h5:6.3f} s; session / baseline = {t_session / t_h5:5.1f}"
    )
    print(
        f"`exo --help`: {t_help:6.3f} s (target <= 0.3 s); bare interpreter {t_py:6.3f} s; ratio {t_help / t_py:4.1f}"
    )
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
