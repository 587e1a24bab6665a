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
trials. A probe process whose parent died without stopping it (killed, or its pipe closed)
ends by itself within about 0.1 s: it looks at its parent every 200 wake-ups.
"""

from __future__ import annotations

import bisect
import contextlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_CHILD = r"""
import os, sys, time
threshold, period, cpu = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
priority = int(sys.argv[4]) if len(sys.argv) > 4 else 0
parent = int(sys.argv[5]) if len(sys.argv) > 5 else os.getppid()
if cpu >= 0 and hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {cpu})
if priority > 0:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError):
        print("nofifo", flush=True)
mono = time.clock_gettime
M = time.CLOCK_MONOTONIC
print("clock", repr(mono(M)), flush=True)
last = mono(M)
n = 0
while True:
    time.sleep(period)
    now = mono(M)
    if now - last > threshold:
        print(repr(last), repr(now), flush=True)
    last = now
    n += 1
    if n % 200 == 0 and os.getppid() != parent:  # the parent died without stopping us: stop
        break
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
    intervals on the ``time.perf_counter`` clock, per CPU.

    The children write to files, read only when a caller asks (:attr:`by_cpu`): no thread of
    this process wakes up to collect them, so the probe takes nothing from a control loop
    running beside it."""

    def __init__(self, threshold_s: float = 0.002, period_s: float = 0.0005, priority: int = 0) -> None:
        self.threshold_s = threshold_s
        self.period_s = period_s
        #: SCHED_FIFO priority of the probe processes (0: normal scheduling); ``fifo_refused``
        #: tells whether the system refused it
        self.priority = priority
        self.fifo_refused = False
        cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [-1]
        self.cpus: list[int] = cpus
        self._by_cpu: dict[int, list[tuple[float, float]]] = {c: [] for c in cpus}
        self.clock_ok = False
        self._procs: list[subprocess.Popen[bytes]] = []
        self._dir: tempfile.TemporaryDirectory[str] | None = None
        self._files: dict[int, Path] = {}
        self._offsets: dict[int, int] = {c: 0 for c in cpus}
        self._cache: tuple[int, list[tuple[float, float]], list[float], float] | None = None

    @property
    def by_cpu(self) -> dict[int, list[tuple[float, float]]]:
        """The stalls of each CPU reported so far."""
        self._collect()
        return self._by_cpu

    @by_cpu.setter
    def by_cpu(self, value: dict[int, list[tuple[float, float]]]) -> None:
        self._by_cpu = value
        self._files = {}

    def _collect(self) -> None:
        """Read the complete lines the children wrote since the last call."""
        for cpu, path in self._files.items():
            with contextlib.suppress(OSError), path.open("rb") as f:
                f.seek(self._offsets[cpu])
                chunk = f.read()
                end = chunk.rfind(b"\n") + 1
                self._offsets[cpu] += end
                out = self._by_cpu[cpu]
                for line in chunk[:end].split(b"\n"):
                    parts = line.split()
                    if parts == [b"nofifo"]:
                        self.fifo_refused = True
                    elif len(parts) == 2 and parts[0] != b"clock":
                        out.append((float(parts[0]), float(parts[1])))

    @property
    def stalls(self) -> list[tuple[float, float]]:
        """Every stall of every CPU, by start time."""
        return self._sorted()[0]

    def _sorted(self) -> tuple[list[tuple[float, float]], list[float], float]:
        """(stalls by start, their starts, the longest duration), rebuilt only when new stalls came."""
        n = sum(len(v) for v in self.by_cpu.values())
        if self._cache is None or self._cache[0] != n:
            every = sorted(x for v in self._by_cpu.values() for x in list(v))
            longest = max((b - a for a, b in every), default=0.0)
            self._cache = (len(every), every, [a for a, _ in every], longest)
        _, every, starts, longest = self._cache
        return every, starts, longest

    def start(self, timeout_s: float = 5.0) -> StallProbe:
        self._dir = tempfile.TemporaryDirectory(prefix="exo-stall-probe-")
        for cpu in self.cpus:
            path = Path(self._dir.name) / f"cpu{cpu}.txt"
            with path.open("wb") as out:
                proc = subprocess.Popen(
                    [
                        sys.executable,
                        "-c",
                        _CHILD,
                        repr(self.threshold_s),
                        repr(self.period_s),
                        str(cpu),
                        str(self.priority),
                        str(os.getpid()),
                    ],
                    stdout=out,
                    stderr=subprocess.DEVNULL,
                )
            self._procs.append(proc)
            self._files[cpu] = path
        # every child has started when its first line (its clock) is there
        deadline = time.perf_counter() + timeout_s
        first: dict[int, bytes] = {}
        while len(first) < len(self._files) and time.perf_counter() < deadline:
            for cpu, path in self._files.items():
                with contextlib.suppress(OSError):
                    lines = [x for x in path.read_bytes().split(b"\n") if x and x != b"nofifo"]
                    if lines and lines[0].startswith(b"clock"):
                        first[cpu] = lines[0]
            time.sleep(0.01)
        clocks = [line.split() for line in first.values()]
        # the same clock as perf_counter here? (it is on Linux)
        self.clock_ok = len(clocks) == len(self._files) and all(
            len(c) == 2 and c[0] == b"clock" and abs(float(c[1]) - time.perf_counter()) < timeout_s + 0.5
            for c in clocks
        )
        return self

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
        self._collect()
        self._files = {}
        if self._dir is not None:
            self._dir.cleanup()
            self._dir = None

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
