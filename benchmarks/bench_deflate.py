"""What deflating the chunks while a trial is written saves at close (exo_cli.trial.deflate, #30).

For a trial file given (from ``exo run-trial``), its rows are written again through
:class:`~exo_cli.trial.writer.TrialWriter` in drains of ``--block`` rows, with the loop's own
work between drains stood in for by ``--busy-ms`` of busy Python (the simulated plant's loop
keeps one core busy), then the file is closed (compressed copy, read back, compared, swapped
in). Alternated runs with the helper process (``on``) and without it (``off``: the baseline,
everything deflated at close), the same run; medians and the ratio on / off.

    exo run-trial protocols/stoop-8s.toml --subject S1 --out /tmp/x10
    python benchmarks/bench_deflate.py /tmp/x10/*.h5 --runs 5
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np

import exo_cli.trial.writer as writer_mod
from exo_cli.trial.deflate import ChunkDeflater


def _busy(seconds: float) -> None:
    end = time.perf_counter() + seconds
    x = 0
    while time.perf_counter() < end:
        x += 1


def one(src: dict[str, Any], dest: Path, on: bool, block: int, busy_s: float) -> tuple[float, float]:
    writer_mod.ChunkDeflater = ChunkDeflater if on else (lambda *a: None)  # type: ignore[assignment,misc]
    w = writer_mod.TrialWriter(dest, src["attrs"], truth="truth" in src, timing=False)
    n = len(src["signals"]["time"])
    appends = 0.0
    for i in range(0, n, block):
        t = time.perf_counter()
        w.append({g: {k: v[i : i + block] for k, v in src[g].items()} for g in ("signals", "truth") if g in src})
        w.flush()
        appends += time.perf_counter() - t
        _busy(busy_s)
    t = time.perf_counter()
    w.close("complete")
    return appends, time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("file", type=Path)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--block", type=int, default=16_600, help="rows per drain")
    ap.add_argument("--busy-ms", type=float, default=100.0, help="the loop's work between drains")
    args = ap.parse_args()
    with h5py.File(args.file, "r") as f:
        src: dict[str, Any] = {g: {k: f[g][k][()] for k in f[g]} for g in ("signals", "truth") if g in f}
        src["attrs"] = {k: v for k, v in f.attrs.items() if k not in ("schema", "status", "abort_reason")}
    times: dict[bool, list[tuple[float, float]]] = {True: [], False: []}
    with tempfile.TemporaryDirectory(dir=args.file.parent) as tmp:
        for r in range(args.runs):
            for on in (r % 2 == 0, r % 2 != 0):
                dest = Path(tmp) / f"t{r}{int(on)}.h5"
                times[on].append(one(src, dest, on, args.block, args.busy_ms / 1e3))
                with h5py.File(dest, "r") as g:
                    for k, v in src["signals"].items():
                        assert np.array_equal(g["signals"][k][()], v, equal_nan=True), k
                dest.unlink()
    rows = len(src["signals"]["time"])
    print(
        f"{args.file.name}: {rows} rows, drains of {args.block},"
        f" {args.busy_ms:.0f} ms of loop between, {args.runs} runs"
    )
    print(f"{'':24s} {'appends s':>10s} {'close s':>8s} {'both s':>7s}")
    med = {}
    for on in (False, True):
        a = statistics.median(x for x, _ in times[on])
        c = statistics.median(y for _, y in times[on])
        b = statistics.median(x + y for x, y in times[on])
        med[on] = (a, c, b)
        label = "deflated while written" if on else "deflated at close"
        print(f"{label:24s} {a:10.3f} {c:8.3f} {b:7.3f}")
    print(
        f"ratio on/off: close {med[True][1] / med[False][1]:.2f}x, appends + close {med[True][2] / med[False][2]:.2f}x"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
