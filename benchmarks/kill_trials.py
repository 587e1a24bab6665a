"""Crash safety: kill `exo run-trial` with SIGKILL at random moments, then check the files.

For each of N kills (default 20) the script starts the paper's 3-subject session on the
simulated plant in a fresh folder, waits a random time, sends SIGKILL, and then opens every
trial file with h5py and with h5dump (when installed). It prints how many files opened, their
status (must stay `running`), and the largest loss in wall time: the kill time minus the file's
`last_flush_unix_s` attribute (the writer flushes every 0.1 s; the contract allows 0.5 s).

    python benchmarks/kill_trials.py [--kills 20] [--seed 1]
"""

from __future__ import annotations

import argparse
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    exo = shutil.which("exo") or sys.exit("exo is not on PATH: pip install . first")
    h5dump = shutil.which("h5dump")
    opened = dumped = running = files_total = 0
    worst_loss = 0.0
    rows_seen: list[int] = []
    losses: list[float] = []
    kills_ok = 0
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.kills):
            out = Path(tmp) / f"run{i}"
            proc = subprocess.Popen(
                [exo, "run-trial", str(ROOT / "protocols/stoop-8s.toml"), "--subject", "all", "--out", str(out), "-q"],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            # wait until the trial files exist (start-up: imports, cached kernels), then kill at
            # a random moment of the session (it lasts 1-3 s of wall time)
            t0 = time.monotonic()
            while len(list(out.glob("*.h5"))) < 3 and proc.poll() is None and time.monotonic() - t0 < 60:
                time.sleep(0.01)
            time.sleep(rng.uniform(0.0, 1.2))
            t_kill = time.time()
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            files = sorted(out.glob("*.h5"))
            files_total += len(files)
            opened_before = opened
            for f in files:
                try:
                    with h5py.File(f, "r") as h:
                        status = h.attrs["status"]
                        rows = h["signals/time"].shape[0]
                        loss = t_kill - float(h.attrs["last_flush_unix_s"])
                    opened += 1
                    running += status == "running"
                    rows_seen.append(rows)
                    if status == "running":
                        worst_loss = max(worst_loss, loss)
                        losses.append(loss)
                except Exception as err:
                    print(f"  {f.name}: does not open ({err})")
                    continue
                if h5dump:
                    ok = subprocess.run([h5dump, "-H", str(f)], capture_output=True).returncode == 0
                    dumped += ok
            kills_ok += len(files) == 3 and opened - opened_before == 3
            mine = losses[-len(files) :] if files else []
            print(
                f"kill {i + 1:2d}: {len(files)} files, rows {rows_seen[-len(files) :] if files else []}, "
                f"loss {max(mine) * 1e3 if mine else 0:.0f} ms"
            )
    print(f"\nkills: {args.kills}; kills that left all 3 trial files readable: {kills_ok} of {args.kills}")
    print(f"trial files found: {files_total}")
    print(f"opened with h5py: {opened} of {files_total}")
    if h5dump:
        print(f"read by h5dump -H: {dumped} of {files_total}")
    print(f"status still 'running': {running} of {opened}")
    print(f"largest loss (kill time - last flush), wall time: {worst_loss * 1e3:.0f} ms (limit 500 ms)")
    return 0 if kills_ok == args.kills and worst_loss <= 0.5 else 1


if __name__ == "__main__":
    raise SystemExit(main())
