"""The machine's own timing floor: how late a thread that does nothing but wake every period is.

No loop on a computer can be more punctual than that computer lets a sleeping thread be. The
standard tool for measuring it is ``cyclictest`` (Debian package ``rt-tests``): one SCHED_FIFO
thread (at the rig file's priority) waking on absolute 1 ms deadlines, its lateness kept in a
histogram (``-h``/``--histfile``), memory locked (``-m``). :func:`run_cyclictest` runs it and
:func:`parse_histogram` reads that file. Where cyclictest is not installed (or fails),
:func:`probe_floor` measures the same with the built-in stall probe
(:mod:`exo_cli.rig.stall_probe`): a sleeping process per CPU that reports every wake-up later
than a threshold.

Counting differs between the two and the loop, and the figures say so: cyclictest skips the
periods a stall swallowed (a 20 ms stall is one late sample), while the control loop runs every
missed tick (the same stall makes about 20 late ticks), so "late ticks per 10 000" of the loop
exceeds the floor's by the ticks each stall costs it even when the loop adds nothing.
:meth:`Floor.late_episodes_1ms` of a loop's lateness counts the way cyclictest does.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: the histogram's range: latencies beyond it are counted as overflows (their values unknown, the
#: maximum excepted); 50 ms covers everything but a machine freeze
HISTOGRAM_US = 50_000


@dataclass
class Floor:
    """Lateness of a sleeping thread's wake-ups, in seconds (``source``: how it was measured)."""

    source: str
    samples: int
    median_s: float
    p99_s: float
    p999_s: float
    max_s: float
    late_1ms: int  #: wake-ups later than 1 ms
    priority: int = 0
    cpu: int = -1
    note: str = ""  #: what to keep in mind reading the figures (one sentence, or empty)
    #: a percentile the measurement cannot resolve is at most this (the probe's threshold): 0 if exact
    resolution_s: float = 0.0

    def us(self, x: float) -> str:
        """A lateness for people: "<= N us" where the measurement cannot tell lower values apart."""
        return f"<= {x * 1e6:.0f} us" if self.resolution_s and x <= self.resolution_s else f"{x * 1e6:.0f} us"

    @property
    def late_per_10k(self) -> float:
        return 1e4 * self.late_1ms / self.samples if self.samples else float("nan")


def late_episodes_1ms(lateness_s: np.ndarray, period_s: float = 0.001) -> int:
    """Runs of consecutive ticks later than 1 ms, counted once each: how cyclictest, which skips
    the periods a stall swallowed, would have counted the loop's late ticks."""
    late = np.asarray(lateness_s) > 1e-3
    if not late.size:
        return 0
    starts = late & ~np.concatenate(([False], late[:-1]))
    return int(starts.sum())


def parse_histogram(text: str, *, source: str = "cyclictest") -> Floor:
    """Read cyclictest's histogram (``-h US --histfile=PATH``, one thread): lines ``usec count``,
    then ``# Total``, ``# Max Latencies``, ``# Histogram Overflows``. Raises ValueError for text
    that is not one."""
    counts: dict[int, int] = {}
    overflows = 0
    max_us: int | None = None
    for line in text.splitlines():
        line = line.strip()
        if not line:
            continue
        if line.startswith("#"):
            key, _, rest = line[1:].partition(":")
            key, words = key.strip(), rest.split()
            if key == "Max Latencies" and words:
                max_us = int(words[0])
            elif key == "Histogram Overflows" and words:
                overflows = int(words[0])
            continue
        parts = line.split()
        if len(parts) < 2 or not parts[0].isdigit() or not parts[1].isdigit():
            raise ValueError(f"not a cyclictest histogram line: {line!r}")
        if int(parts[1]):
            counts[int(parts[0])] = counts.get(int(parts[0]), 0) + int(parts[1])
    if max_us is None:
        raise ValueError("no '# Max Latencies' line: not a cyclictest histogram")
    n_hist = sum(counts.values())
    n = n_hist + overflows
    if n == 0:
        raise ValueError("the histogram is empty: cyclictest measured nothing")
    buckets = sorted(counts)
    cum = np.cumsum([counts[b] for b in buckets])

    def quantile(q: float) -> float:
        rank = q * n
        i = int(np.searchsorted(cum, rank, side="left"))
        return (buckets[i] if i < len(buckets) else max_us) * 1e-6  # in the overflows: the max stands for it

    late = sum(c for b, c in counts.items() if b > 1000) + overflows
    return Floor(
        source=source,
        samples=n,
        median_s=quantile(0.5),
        p99_s=quantile(0.99),
        p999_s=quantile(0.999),
        max_s=max_us * 1e-6,
        late_1ms=late,
        note="cyclictest skips the periods a stall swallowed: one late sample per stall",
    )


def cyclictest_path() -> str | None:
    return shutil.which("cyclictest")


def cyclictest_command(
    exe: str, seconds: float, priority: int, cpu: int, lock_memory: bool, histfile: str, interval_us: int = 1000
) -> list[str]:
    """cyclictest at the rig file's priority (0: ``--policy=other``), on its CPU, one thread."""
    cmd = [
        exe,
        "-q",
        "-i",
        str(interval_us),
        "-D",
        f"{max(1, round(seconds))}s",
        "-h",
        str(HISTOGRAM_US),
        f"--histfile={histfile}",
    ]
    cmd += ["-p", str(priority)] if priority > 0 else ["--policy=other"]
    if cpu >= 0:
        cmd += ["-a", str(cpu)]
    if lock_memory:
        cmd.append("-m")
    return cmd


def run_cyclictest(
    seconds: float, priority: int, cpu: int = -1, lock_memory: bool = True, exe: str | None = None
) -> Floor:
    """Run cyclictest for ``seconds`` and read its histogram; RuntimeError (with its own words)
    if it is missing or fails (no privilege for the priority, a CPU it cannot use)."""
    exe = exe or cyclictest_path()
    if exe is None:
        raise RuntimeError("cyclictest is not installed (Debian/Ubuntu: apt-get install rt-tests)")
    with tempfile.TemporaryDirectory(prefix="exo-cyclictest-") as tmp:
        hist = str(Path(tmp) / "histogram.txt")
        cmd = cyclictest_command(exe, seconds, priority, cpu, lock_memory, hist)
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 30)
        except (OSError, subprocess.TimeoutExpired) as err:
            raise RuntimeError(f"cyclictest could not run ({err})") from None
        text = Path(hist).read_text() if Path(hist).exists() else ""
        if proc.returncode != 0 or not text:
            said = (proc.stderr or proc.stdout).strip().splitlines()
            raise RuntimeError(f"cyclictest failed (exit {proc.returncode}: {said[-1] if said else 'no output'})")
    try:
        floor = parse_histogram(text)
    except ValueError as err:
        raise RuntimeError(f"cyclictest's histogram could not be read ({err})") from None
    floor.priority, floor.cpu = priority, cpu
    return floor


def probe_floor(
    seconds: float, period_s: float = 0.001, threshold_s: float = 0.0002, cpu: int = -1, priority: int = 0
) -> Floor:
    """The floor from the stall probe: one sleeping process per CPU waking every ``period_s``
    (SCHED_FIFO ``priority`` where allowed), reporting wake-ups more than ``threshold_s`` late; the
    worst CPU (or ``cpu``) is the floor. Percentiles below the threshold are reported as the
    threshold (:attr:`Floor.resolution_s`). It sleeps a relative period, so its samples are a
    little fewer than the periods."""
    from exo_cli.rig.stall_probe import StallProbe

    with StallProbe(threshold_s=period_s + threshold_s, period_s=period_s, priority=priority) as probe:
        t0 = time.perf_counter()
        time.sleep(seconds)
        t1 = time.perf_counter()
        by_cpu = probe.by_cpu
    prio = 0 if probe.fifo_refused else priority
    best: Floor | None = None
    n = max(1, int((t1 - t0) / period_s))
    for c, stalls in by_cpu.items():
        if cpu >= 0 and c != cpu:
            continue
        late = np.sort(np.array([b - a - period_s for a, b in stalls if a >= t0 and b <= t1]))[::-1]

        def quantile(q: float, late: np.ndarray = late) -> float:
            k = int(n * (1.0 - q))  # the k-th largest of n wake-ups
            return float(late[k]) if k < late.size else threshold_s

        f = Floor(
            source="stall probe",
            samples=n,
            median_s=quantile(0.5),
            p99_s=quantile(0.99),
            p999_s=quantile(0.999),
            max_s=float(late[0]) if late.size else threshold_s,
            late_1ms=int(np.count_nonzero(late > 1e-3)),
            cpu=c,
            resolution_s=threshold_s,
            priority=prio,
            note=f"the built-in stall probe (cyclictest not used); figures of {threshold_s * 1e6:.0f} us "
            "mean 'at most that'" + (": SCHED_FIFO was refused, normal scheduling" if probe.fifo_refused else ""),
        )
        if best is None or (f.p999_s, f.max_s) > (best.p999_s, best.max_s):
            best = f
    if best is None:
        raise RuntimeError("the stall probe measured nothing")
    return best


def measure_floor(seconds: float, priority: int, cpu: int = -1, lock_memory: bool = True) -> tuple[Floor, str | None]:
    """cyclictest when it is installed and works, else the stall probe; and why not cyclictest."""
    why: str | None = None
    if cyclictest_path() is not None:
        try:
            return run_cyclictest(seconds, priority, cpu, lock_memory), None
        except RuntimeError as err:
            why = str(err)
    else:
        why = "cyclictest is not installed (Debian/Ubuntu: apt-get install rt-tests)"
    with contextlib.suppress(AttributeError):
        if cpu >= 0 and cpu not in os.sched_getaffinity(0):
            cpu = -1
    return probe_floor(seconds, cpu=cpu, priority=priority), why


#: issue 13's targets for the loop, against the floor measured in the same run
LOOP_P99_OVER_FLOOR_S = 150e-6
LOOP_P999_OVER_FLOOR_S = 500e-6
LOOP_LATE_OVER_FLOOR_PER_10K = 2.0
LOOP_COMPUTE_P99_S = 150e-6
LOOP_RATE_TOLERANCE = 0.0005
#: issue 5's absolute targets for the loop (a floor that misses them leaves the loop no chance)
ABSOLUTE_P99_S = 200e-6
ABSOLUTE_P999_S = 500e-6
ABSOLUTE_LATE_PER_10K = 1.0


@dataclass
class Verdict:
    """Whether the machine holds each timeout and target: (ok, sentence) per item."""

    timeouts: list[tuple[bool, str]]
    absolute: list[tuple[bool, str]]
    loop_budget: str

    @property
    def holds_timeouts(self) -> bool:
        return all(ok for ok, _ in self.timeouts)


def judge(floor: Floor, timeouts: dict[str, float], period_s: float = 0.001) -> Verdict:
    """``timeouts``: name -> seconds (the rig file's drive and IMU timeouts). A timeout holds when
    the worst wake-up lateness plus one tick (the sample the loop then reads is a tick old) stays
    under it: longer, and a healthy rig looks silent and the trial stops."""
    out: list[tuple[bool, str]] = []
    for name, limit in timeouts.items():
        worst = floor.max_s + period_s
        if worst < limit:
            out.append((True, f"{name} {limit * 1e3:g} ms: holds (worst wake-up {floor.max_s * 1e3:.2f} ms late)"))
        else:
            out.append(
                (
                    False,
                    f"{name} {limit * 1e3:g} ms: the machine held a sleeping thread back "
                    f"{floor.max_s * 1e3:.1f} ms: a trial would stop on a healthy rig",
                )
            )

    res = floor.us
    absolute = [
        (floor.p99_s <= ABSOLUTE_P99_S, f"lateness p99 <= {ABSOLUTE_P99_S * 1e6:.0f} us: floor {res(floor.p99_s)}"),
        (
            floor.p999_s <= ABSOLUTE_P999_S,
            f"lateness p99.9 <= {ABSOLUTE_P999_S * 1e6:.0f} us: floor {res(floor.p999_s)}",
        ),
        (
            floor.late_per_10k <= ABSOLUTE_LATE_PER_10K,
            f"later than 1 ms <= {ABSOLUTE_LATE_PER_10K:g} per 10 000: floor {floor.late_per_10k:.1f}",
        ),
    ]
    budget = (
        f"lateness p99 <= {(floor.p99_s + LOOP_P99_OVER_FLOOR_S) * 1e6:.0f} us, "
        f"p99.9 <= {(floor.p999_s + LOOP_P999_OVER_FLOOR_S) * 1e6:.0f} us, "
        f"later than 1 ms <= {floor.late_per_10k + LOOP_LATE_OVER_FLOOR_PER_10K:.1f} per 10 000, "
        f"tick compute p99 <= {LOOP_COMPUTE_P99_S * 1e6:.0f} us, "
        f"mean rate within {LOOP_RATE_TOLERANCE * 100:g} % of 1 kHz"
    )
    return Verdict(timeouts=out, absolute=absolute, loop_budget=budget)
