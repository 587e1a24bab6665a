"""What a tick's work costs right after the loop slept, against the same work back to back (issue 13).

The 1 kHz loop sleeps about 0.9 ms of every 1 ms. On a machine whose CPUs lose their state while
idle (a virtual machine's vCPU leaving the guest, deep C-states, another process on the CPU), the
first work after the wake-up is slower than the same work done again at once. This measures that
cost, in one process, on three pieces of a tick:

- ``recv``: one waiting frame received through python-can on an ``exo_unix`` bus
  (``exo_cli.rig.unixcan``), as the tick's CAN drain does;
- ``syscall``: one trivial system call (``os.getppid``);
- ``python``: a small block of pure Python (a few hundred dictionary and float operations, about
  the supervisor's and controller's share of a tick).

Each is timed ``--n`` times back to back, and ``--n`` times each right after a sleep of
``--sleep-us`` (the frame sent before the sleep), with the loop's own real-time settings
(``exo_cli.run.realtime.apply``: ``--priority``, ``--cpu``, ``--cpu-dma-latency-us``). Prints
median and p99 per piece and the ratio after-sleep / back-to-back. On this project's 2-core VM a
frame's receive cost several times more after the sleep, which is why the tick's compute
(``benchmarks/profile_tick.py``) is larger than the sum of its parts measured warm. Not a test.
Usage: ``python benchmarks/bench_wake_cost.py [--n 3000] [--sleep-us 900] [--priority 80] [--cpu -1]
[--cpu-dma-latency-us 0]``.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

import can
import numpy as np

from exo_cli.rig.unixcan import UnixCanBus
from exo_cli.run import realtime


def python_block(state: dict[str, float]) -> None:
    """About the tick's own arithmetic: a few hundred float and dictionary operations."""
    for k in range(60):
        v = state["a"] * 0.999 + state["b"] * 0.001
        state["a"] = v if v < 1e6 else 0.0
        state["b"] = state["b"] + k * 1e-3


def timed(work: Callable[[], None], before: Callable[[], None], sleep_s: float, n: int) -> np.ndarray:
    out = np.empty(n)
    for i in range(n):
        before()
        if sleep_s > 0:
            time.sleep(sleep_s)
        t = time.perf_counter_ns()
        work()
        out[i] = time.perf_counter_ns() - t
    return out / 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=3000)
    ap.add_argument("--sleep-us", type=float, default=900.0)
    ap.add_argument("--priority", type=int, default=80)
    ap.add_argument("--cpu", type=int, default=-1)
    ap.add_argument("--cpu-dma-latency-us", type=int, default=0, help="-1: no PM QoS request")
    args = ap.parse_args()
    rt = realtime.apply(args.priority, args.cpu, True, cpu_dma_latency_us=args.cpu_dma_latency_us)
    applied = (
        (f"SCHED_FIFO {rt.priority}" if rt.priority else "normal scheduling")
        + f", CPU {args.cpu}, cpu_dma_latency {args.cpu_dma_latency_us} us"
        + (f" (refused: {'; '.join(rt.refused)})" if rt.refused else "")
    )
    channel = f"wake-{os.getpid()}"
    tx, rx = UnixCanBus(channel=channel), UnixCanBus(channel=channel)
    frame = can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False)
    state = {"a": 1.0, "b": 0.0}
    pieces: dict[str, tuple[Callable[[], None], Callable[[], None]]] = {
        "recv": (lambda: rx.recv(0.0) and None, lambda: tx.send(frame)),
        "syscall": (lambda: os.getppid() and None, lambda: None),
        "python": (lambda: python_block(state), lambda: None),
    }
    print(f"load {os.getloadavg()[0]:.1f}, {applied}, {args.n} of each, sleep {args.sleep_us:.0f} us")
    print(f"{'piece':8s} {'back to back':>20s} {'after the sleep':>20s} {'ratio (median, p99)':>22s}")
    try:
        for name, (work, before) in pieces.items():
            warm = timed(work, before, 0.0, args.n)
            cold = timed(work, before, args.sleep_us * 1e-6, args.n)
            w50, w99 = np.percentile(warm, [50, 99])
            c50, c99 = np.percentile(cold, [50, 99])
            print(
                f"{name:8s} {w50:8.1f} / {w99:7.1f} us {c50:8.1f} / {c99:7.1f} us {c50 / w50:10.1f}x {c99 / w99:8.1f}x"
            )
    finally:
        tx.shutdown()
        rx.shutdown()
        rt.restore()


if __name__ == "__main__":
    main()
