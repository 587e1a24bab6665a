"""What every part of the rig-loop benchmark shares: the protocol, the bench-only
safety overrides, the realtime settings (set from the options), the CAN link to the emulator
process, and the loopback-only network namespace."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
#: the benchmark script: its helper processes are this script again (``--serve-...``)
ENTRY = ROOT / "benchmarks" / "bench_rig_loop.py"
#: the [realtime] settings of the loop, the Python floor and cyclictest (set from the options)
REALTIME: dict[str, Any] = {"priority": 80, "cpu": -1, "lock": True}
EMULATOR_NICE = -10  #: the emulator process's threads (see Emulator.detach_from_machine)
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"
GROUP = "239.74.163.{}"
CAN_LINK = {"interface": "udp_multicast"}  #: to the emulator process (--can, emulator_link)
#: the loopback-only namespace: multicast on lo; and a Unix datagram queue of 1000 (Linux's
#: default 10 would drop exo_unix frames whenever a reader stands still for 5 ms: a set-up
#: holding the interpreter lock, a machine stall)
NETNS_SETUP = (
    "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo"
    " && sysctl -q -w net.unix.max_dgram_qlen=1000"
)
CLEAR_S = 0.05  #: a tick this long after the end of a machine stall counts as clear of it
BENCH_SAFETY = {
    "safety.drive_timeout_s": 1.0,
    "safety.imu_timeout_s": 1.0,
    "safety.max_angle_step_rad": 3.0,
    "safety.max_force_rate_n_s": 1e7,
    "safety.follow_time_s": 5.0,
}


def overrides(seconds: float) -> dict[str, Any]:
    cycles = max(1, int((seconds - 3.0) // 8.0))
    lead_out = max(0.2, seconds - 2.0 - 8.0 * cycles)
    return {"timing.cycles": cycles, "timing.lead_out_s": lead_out, **BENCH_SAFETY}


def off_loop_cpu() -> None:
    """Keep this process off the loop's CPU when the loop is pinned (``--cpu``): every thread it has
    (numpy's OpenBLAS thread is started at import, before this runs), and the ones it starts later
    (they inherit the affinity of the thread that starts them)."""
    cpu = REALTIME["cpu"]
    others = set(os.sched_getaffinity(0)) - {cpu}
    if cpu >= 0 and others:
        for tid in os.listdir("/proc/self/task"):
            with contextlib.suppress(OSError):
                os.sched_setaffinity(int(tid), others)


def in_netns() -> bool:
    """True when this process is in a network namespace with no route but loopback."""
    try:
        routes = Path("/proc/net/route").read_text().splitlines()[1:]
    except OSError:
        return False
    return all(line.split()[0] == "lo" for line in routes if line.strip())


def reexec_in_netns() -> int | None:
    """Run this benchmark again in a fresh loopback-only network namespace (root, unshare and ip
    needed); None if that is not possible here."""
    import shutil

    if os.geteuid() != 0 or not shutil.which("unshare") or not shutil.which("ip"):
        return None
    setup = NETNS_SETUP
    args = " ".join(f"'{a}'" for a in [sys.executable, str(ENTRY), *sys.argv[1:], "--netns", "no"])
    return subprocess.call(["unshare", "--net", "sh", "-c", f"{setup} && exec {args}"])
