"""Benchmark: one frame of ``exo watch``'s live scope (exo_cli/stream/watch.py), blitted against a
full redraw of the same figure (the baseline, measured in the same run), on 10 s of 1 kHz data
with 33 new rows per frame (30 frames per second of a 1 kHz trial).

With the Agg backend (default) it times the drawing itself; with ``--backend TkAgg`` under a
display (``xvfb-run -a python benchmarks/bench_watch.py --backend TkAgg``) it includes handing
the pixels to the window. Not a test; prints figures.

Usage: ``python benchmarks/bench_watch.py [--frames 200] [--backend Agg|TkAgg]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--backend", default="Agg")
    args = ap.parse_args()
    import matplotlib

    matplotlib.use(args.backend)
    import matplotlib.pyplot as plt

    from exo_cli.stream import watch as w
    from exo_cli.trial.schema import SIGNAL_NAMES

    idx = {n: i for i, n in enumerate(SIGNAL_NAMES)}
    n = 10_000
    t = np.arange(n) / 1000.0
    rows = np.zeros((n, len(SIGNAL_NAMES)))
    rows[:, idx["time"]] = t
    rows[:, idx["trunk_angle"]] = 1.8 * np.sin(t * np.pi / 8) ** 2
    rows[:, idx["force_ref"]] = 200 * np.sin(rows[:, idx["trunk_angle"]])
    rows[:, idx["force"]] = rows[:, idx["force_ref"]] + np.random.default_rng(0).normal(0, 2, n)
    rows[:, idx["motor_current"]] = np.sin(t)
    rows[:, idx["cycle"]] = 0
    st = w.ScopeState()
    st.add(rows, t + 100.0, [(100.5, "tare: upright tare done; drive enabled")])
    fig = plt.figure(figsize=(12.0, 7.0), dpi=100)
    scope = w.Scope(fig, "bench_watch", {}, 10.0)
    if args.backend.lower() != "agg":
        plt.show(block=False)
        plt.pause(0.2)
    scope.update(st)
    scope.capture_background()
    step = [0]

    def new_rows() -> None:
        step[0] += 1
        new = rows[-33:].copy()
        new[:, idx["time"]] += step[0] * 0.033
        st.add(new, new[:, idx["time"]] + 100.0, [])
        scope.update(st)

    def blit() -> None:
        new_rows()
        scope.blit()
        fig.canvas.flush_events()

    def full() -> None:
        new_rows()
        scope.draw_full()
        fig.canvas.flush_events()

    out = {}
    for name, frame in (("full redraw", full), ("blit", blit)):
        frame()
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(args.frames):
            frame()
        out[name] = ((time.perf_counter() - t0) / args.frames, (time.process_time() - c0) / args.frames)
    base = out["full redraw"][0]
    print(f"bench_watch: {args.frames} frames, backend {args.backend}, figure 1200 x 700 px")
    for name, (wall, cpu) in out.items():
        print(
            f"  {name:12s} {wall * 1e3:7.1f} ms per frame ({1 / wall:6.1f} fps), CPU {cpu * 1e3:6.1f} ms, "
            f"{wall / base:.2f}x the full redraw"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
