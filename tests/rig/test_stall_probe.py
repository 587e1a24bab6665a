"""The stall probe's interval arithmetic (no processes started: stalls are given)."""

from __future__ import annotations

import random

import pytest

from exo_cli.rig.stall_probe import StallProbe, _intersect


def disjoint(rng: random.Random, n: int) -> list[tuple[float, float]]:
    t, out = 0.0, []
    for _ in range(n):
        t += rng.uniform(0.001, 0.05)
        d = rng.uniform(0.001, 0.03)
        out.append((t, t + d))
        t += d
    return out


def brute_intersection(x: list[tuple[float, float]], y: list[tuple[float, float]]) -> float:
    return sum(max(0.0, min(b, d) - max(a, c)) for a, b in x for c, d in y)


@pytest.mark.parametrize("seed", range(5))
def test_intersection_matches_brute_force(seed: int) -> None:
    rng = random.Random(seed)
    x, y = disjoint(rng, 200), disjoint(rng, 150)
    got = sum(b - a for a, b in _intersect(x, y))
    assert got == pytest.approx(brute_intersection(x, y), rel=1e-12, abs=1e-12)


def probe_with(stalls: dict[int, list[tuple[float, float]]]) -> StallProbe:
    probe = StallProbe()
    probe.by_cpu = {cpu: list(v) for cpu, v in stalls.items()}
    return probe


def test_frozen_is_where_every_cpu_stood_still() -> None:
    probe = probe_with({0: [(1.0, 1.05), (2.0, 2.01)], 1: [(1.02, 1.10), (3.0, 3.2)]})
    assert probe.frozen_s(0.0, 10.0) == pytest.approx(0.03)
    assert probe.frozen_s(1.03, 10.0) == pytest.approx(0.02)  # clipped to the window
    assert probe.frozen_s(0.0, 10.0, less_s=0.01) == pytest.approx(0.02)  # 1.02..1.04


def test_longest_and_overlapping_see_stalls_that_started_before_the_window() -> None:
    probe = probe_with({0: [(1.0, 1.2), (1.5, 1.51)], 1: [(1.3, 1.31)]})
    assert probe.overlapping(1.1, 1.305) == [(1.0, 1.2), (1.3, 1.31)]
    assert probe.longest(1.19, 1.6) == pytest.approx(0.2)
    assert probe.longest(1.21, 1.29) == 0.0
    probe.by_cpu[1].append((1.25, 1.28))  # a new report is seen at once
    assert probe.longest(1.21, 1.29) == pytest.approx(0.03)


def test_the_probe_processes_end_when_their_parent_is_killed() -> None:
    """A parent killed without stop() (SIGKILL, a closed pipe) leaves no probe running: each
    probe process sees its parent gone and ends by itself."""
    import os
    import signal
    import subprocess
    import sys
    import time

    parent = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\n"
            "from exo_cli.rig.stall_probe import StallProbe\n"
            "p = StallProbe().start()\n"
            "print(' '.join(str(c.pid) for c in p._procs), flush=True)\n"
            "time.sleep(60)\n",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert parent.stdout is not None
    pids = [int(x) for x in parent.stdout.readline().split()]
    assert pids
    parent.send_signal(signal.SIGKILL)
    parent.wait()

    def alive(pid: int) -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        # a zombie (ended, not yet reaped by init) counts as ended
        try:
            with open(f"/proc/{pid}/stat") as f:
                return f.read().split(")")[-1].split()[0] != "Z"
        except OSError:
            return False

    deadline = time.monotonic() + 10.0
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    left = [p for p in pids if alive(p)]
    for p in left:  # do not leave them behind even when the test fails
        os.kill(p, signal.SIGKILL)
    assert not left
