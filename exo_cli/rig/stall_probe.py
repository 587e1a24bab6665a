"""Is this computer fit for a 1 kHz loop? A probe that measures how long the machine freezes.

A separate process sleeps 0.5 ms at a time and reports every wake-up that came later than a
threshold, as an interval of ``CLOCK_MONOTONIC`` (the clock of ``time.perf_counter`` on Linux).
A process that does nothing but sleep is late only when the operating system (or the
hypervisor under a virtual machine) did not run it, so its stalls are the machine's, not the
control loop's. Tests and the rig benchmark use it to tell a loop that was late from a machine
that stood still; an operator can run ``python -m exo_cli.rig.stall_probe 10`` on the rig PC
before anyone wears the device: any stall longer than the drive timeout (10 ms) would stop
trials.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time

_CHILD = r"""
import sys, time
threshold, period = float(sys.argv[1]), float(sys.argv[2])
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


class StallProbe:
    """Runs the probe process and keeps the stalls it reports: ``(start_s, end_s)`` intervals
    on the ``time.perf_counter`` clock."""

    def __init__(self, threshold_s: float = 0.002, period_s: float = 0.0005) -> None:
        self.threshold_s = threshold_s
        self.period_s = period_s
        self.stalls: list[tuple[float, float]] = []
        self.clock_ok = False
        self._proc: subprocess.Popen[str] | None = None
        self._reader: threading.Thread | None = None
        self._ready = threading.Event()

    def start(self, timeout_s: float = 5.0) -> StallProbe:
        self._proc = subprocess.Popen(
            [sys.executable, "-c", _CHILD, repr(self.threshold_s), repr(self.period_s)],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, bufsize=1,
        )
        self._reader = threading.Thread(target=self._read, name="stall-probe", daemon=True)
        self._reader.start()
        self._ready.wait(timeout_s)
        return self

    def _read(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        for line in self._proc.stdout:
            parts = line.split()
            if parts and parts[0] == "clock":
                # the same clock as perf_counter here? (it is on Linux)
                self.clock_ok = abs(float(parts[1]) - time.perf_counter()) < 0.5
                self._ready.set()
            elif len(parts) == 2:
                self.stalls.append((float(parts[0]), float(parts[1])))

    def overlapping(self, t0: float, t1: float) -> list[tuple[float, float]]:
        """Stalls that overlap the interval [t0, t1] (perf_counter seconds)."""
        return [(a, b) for a, b in list(self.stalls) if b > t0 and a < t1]

    def longest(self, t0: float, t1: float) -> float:
        """The longest stall overlapping [t0, t1], in s (0 if none)."""
        return max((b - a for a, b in self.overlapping(t0, t1)), default=0.0)

    def stop(self) -> None:
        if self._proc is not None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
            self._proc = None
        if self._reader is not None:
            self._reader.join(timeout=1.0)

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
        stalls = [b - a for a, b in probe.overlapping(t0, t1)]
    over = {ms: sum(1 for s in stalls if s > ms / 1e3) for ms in (2, 5, 10, 20, 50, 100)}
    print(
        f"{seconds:g} s: {len(stalls)} stalls over 2 ms; "
        + ", ".join(f">{ms} ms: {n}" for ms, n in over.items())
        + f"; longest {max(stalls, default=0.0) * 1e3:.1f} ms"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
