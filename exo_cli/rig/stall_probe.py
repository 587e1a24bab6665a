"""Is this computer fit for a 1 kHz loop? A probe that measures how long the machine freezes.

One small process per CPU, pinned to it, sleeps 0.5 ms at a time and reports every wake-up that
came later than a threshold, as an interval of ``CLOCK_MONOTONIC`` (the clock of
``time.perf_counter`` on Linux). A process that does nothing but sleep is late only when the
operating system (or the hypervisor under a virtual machine) did not run its CPU, so its stalls
are the machine's, not the control loop's: :meth:`StallProbe.frozen_s` is the time every CPU
stood still at once (nothing at all could run), :meth:`StallProbe.longest` the longest stall
of any one CPU. Tests and the rig benchmark use it to tell a loop that was late from a machine
that stood still; an operator can run ``python -m exo_cli.rig.stall_probe 10`` on the rig PC
before anyone wears the device: any stall longer than the drive timeout (10 ms) would stop
trials.
"""

from __future__ import annotations

import bisect
import contextlib
import os
import subprocess
import sys
import threading
import time

_CHILD = r"""
import os, sys, time
threshold, period, cpu = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
if cpu >= 0 and hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {cpu})
mono = time.clock_gettime
M = time.CLOCK_MONOTONIC
print("clock", repr(mono(M)), flush=True)
last = mono(M)
while True:
    time.sleep(period)
    now = mono(M)
    if now - last > threshold:
        print(repr(last), repr(now), flush=True)
    last = now
"""


def _intersect(x: list[tuple[float, float]], y: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Where two time-ordered lists of disjoint intervals overlap (one pass over both)."""
    out: list[tuple[float, float]] = []
    i = j = 0
    while i < len(x) and j < len(y):
        a, b = max(x[i][0], y[j][0]), min(x[i][1], y[j][1])
        if b > a:
            out.append((a, b))
        if x[i][1] < y[j][1]:
            i += 1
        else:
            j += 1
    return out


class StallProbe:
    """Runs the probe processes and keeps the stalls they report: ``(start_s, end_s)``
    intervals on the ``time.perf_counter`` clock, per CPU."""

    def __init__(self, threshold_s: float = 0.002, period_s: float = 0.0005) -> None:
        self.threshold_s = threshold_s
        self.period_s = period_s
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [-1]
        self.cpus: list[int] = cpus
        self.by_cpu: dict[int, list[tuple[float, float]]] = {c: [] for c in cpus}
        self.clock_ok = False
        self._procs: list[subprocess.Popen[str]] = []
        self._readers: list[threading.Thread] = []
        self._ready = threading.Barrier(len(cpus) + 1)
        self._cache: tuple[int, list[tuple[float, float]], list[float], float] | None = None

    @property
    def stalls(self) -> list[tuple[float, float]]:
        """Every stall of every CPU, by start time."""
        return self._sorted()[0]

    def _sorted(self) -> tuple[list[tuple[float, float]], list[float], float]:
        """(stalls by start, their starts, the longest duration), rebuilt only when new stalls came."""
        n = sum(len(v) for v in self.by_cpu.values())
        if self._cache is None or self._cache[0] != n:
            every = sorted(x for v in self.by_cpu.values() for x in list(v))
            longest = max((b - a for a, b in every), default=0.0)
            self._cache = (len(every), every, [a for a, _ in every], longest)
        _, every, starts, longest = self._cache
        return every, starts, longest

    def start(self, timeout_s: float = 5.0) -> StallProbe:
        for cpu in self.cpus:
            proc = subprocess.Popen(
                [sys.executable, "-c", _CHILD, repr(self.threshold_s), repr(self.period_s), str(cpu)],
                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, bufsize=1,
            )
            self._procs.append(proc)
            t = threading.Thread(target=self._read, args=(proc, cpu), name=f"stall-probe-{cpu}", daemon=True)
            self._readers.append(t)
            t.start()
        with contextlib.suppress(threading.BrokenBarrierError):
            self._ready.wait(timeout_s)
        return self

    def _read(self, proc: subprocess.Popen[str], cpu: int) -> None:
        assert proc.stdout is not None
        out = self.by_cpu[cpu]
        for line in proc.stdout:
            parts = line.split()
            if parts and parts[0] == "clock":
                # the same clock as perf_counter here? (it is on Linux)
                self.clock_ok = abs(float(parts[1]) - time.perf_counter()) < 0.5
                with contextlib.suppress(threading.BrokenBarrierError):
                    self._ready.wait(0.0 if self._ready.broken else 5.0)
            elif len(parts) == 2:
                out.append((float(parts[0]), float(parts[1])))

    def overlapping(self, t0: float, t1: float) -> list[tuple[float, float]]:
        """Stalls of any CPU that overlap the interval [t0, t1] (perf_counter seconds)."""
        every, starts, longest = self._sorted()
        lo = bisect.bisect_left(starts, t0 - longest)
        hi = bisect.bisect_left(starts, t1)
        return [(a, b) for a, b in every[lo:hi] if b > t0]

    def longest(self, t0: float, t1: float) -> float:
        """The longest stall of any one CPU overlapping [t0, t1], in s (0 if none)."""
        return max((b - a for a, b in self.overlapping(t0, t1)), default=0.0)

    def frozen_s(self, t0: float, t1: float, less_s: float = 0.0) -> float:
        """How long inside [t0, t1] every CPU stood still at once; each CPU's stall shortened
        by ``less_s`` first (a probe's own sleep is part of each reported gap)."""
        common: list[tuple[float, float]] | None = None
        for stalls in self.by_cpu.values():
            mine = [(max(a, t0), min(b - less_s, t1)) for a, b in list(stalls) if b > t0 and a < t1]
            mine = [(a, b) for a, b in mine if b > a]
            common = mine if common is None else _intersect(common, mine)
        return sum(b - a for a, b in common or [])

    def stop(self) -> None:
        for proc in self._procs:
            proc.terminate()
            try:
                proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                proc.kill()
        self._procs = []
        for t in self._readers:
            t.join(timeout=1.0)

    def __enter__(self) -> StallProbe:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def main(argv: list[str] | None = None) -> int:
    """``python -m exo_cli.rig.stall_probe [SECONDS]``: print the machine's stall profile."""
    args = sys.argv[1:] if argv is None else argv
    seconds = float(args[0]) if args else 10.0
    with StallProbe(threshold_s=0.002) as probe:
        t0 = time.perf_counter()
        time.sleep(seconds)
        t1 = time.perf_counter()
        frozen = probe.frozen_s(t0, t1)
        for cpu, found in probe.by_cpu.items():
            stalls = [b - a for a, b in found if b > t0 and a < t1]
            over = {ms: sum(1 for s in stalls if s > ms / 1e3) for ms in (2, 5, 10, 20, 50, 100)}
            print(
                f"CPU {cpu}, {seconds:g} s: {len(stalls)} stalls over 2 ms; "
                + ", ".join(f">{ms} ms: {n}" for ms, n in over.items())
                + f"; longest {max(stalls, default=0.0) * 1e3:.1f} ms"
            )
    print(f"all CPUs stood still together for {frozen * 1e3:.0f} ms of the {seconds:g} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
