"""The rig emulator for the benchmark: in a child process (udp_multicast or exo_unix, as a
real drive is another computer) or in this one (python-can virtual)."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import uuid
from typing import Any

from _rigloop.common import CAN_LINK, EMULATOR_NICE, ENTRY, GROUP, PROTOCOL, REALTIME


def serve_emulator(args: argparse.Namespace) -> int:
    import can

    from exo_cli.protocol import load_protocol
    from exo_cli.rig.emulator import RigEmulator

    proto = load_protocol(PROTOCOL, overrides=json.loads(args.overrides))
    bus = can.Bus(interface=args.can, channel=args.channel)
    emu = RigEmulator(bus, proto, proto.subject("S1"), own_bus=True, watchdog_s=1.0, idle_reset_s=0.5)
    emu.start()
    print(f"IMU {emu.imu_port}", flush=True)
    try:
        sys.stdin.readline()  # until the parent closes our stdin
    finally:
        emu.close()
        st = emu.stats
        print(f"emulator: {st.commands} commands, {st.replies} replies, {st.overruns} overruns", flush=True)
    return 0


def emulator_link() -> tuple[str, str]:
    """The python-can interface and channel to the emulator process (``--can``): udp_multicast
    (a multicast group), or exo_unix (exo_cli/rig/unixcan.py: a Unix datagram socket, one system
    call per frame each way, as a real adapter; issue 13's lighter tick)."""
    if CAN_LINK["interface"] == "exo_unix":
        return "exo_unix", f"bench-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    return "udp_multicast", GROUP.format(100 + os.getpid() % 100)


class Emulator:
    """The emulator in a child process (udp_multicast) or in this one (virtual)."""

    def __init__(self, mode: str, ov: dict[str, Any]) -> None:
        self.mode = mode
        self.summary = ""
        self.proc: subprocess.Popen[str] | None = None
        self.emu: Any = None
        if mode == "process":
            self.interface, self.channel = emulator_link()
            self.proc = subprocess.Popen(
                [
                    sys.executable,
                    str(ENTRY),
                    "--serve-emulator",
                    "--channel",
                    self.channel,
                    "--can",
                    self.interface,
                    "--overrides",
                    json.dumps(ov),
                ],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
                bufsize=1,
            )
            assert self.proc.stdout is not None
            line = self.proc.stdout.readline()
            if not line.startswith("IMU "):
                raise SystemExit(f"the emulator process did not start: {line!r}")
            self.imu_port = line.split(" ", 1)[1].strip()
            self.detach_from_machine()
        else:
            import can

            from exo_cli.protocol import load_protocol
            from exo_cli.rig.emulator import RigEmulator

            self.interface, self.channel = "virtual", f"bench-{uuid.uuid4().hex[:6]}"
            proto = load_protocol(PROTOCOL, overrides=ov)
            bus = can.Bus(interface="virtual", channel=self.channel)
            self.emu = RigEmulator(bus, proto, proto.subject("S1"), own_bus=True, watchdog_s=1.0, idle_reset_s=0.5)
            self.emu.start()
            self.imu_port = self.emu.imu_port

    def detach_from_machine(self) -> None:
        """A real drive is another computer with a CPU of its own: the emulator's threads (all
        started by now) get nice -10 (on a busy machine a starved emulator dropped a third of the
        commands from its socket, and fewer frames to receive made the loop's tick look lighter;
        at SCHED_FIFO it preempted the loop process's other threads while they held the
        interpreter lock the loop then waited for: p99 lateness 1.7 ms instead of a few us), and
        stay off the loop's CPU when it is pinned (``--cpu``)."""
        assert self.proc is not None
        cpu = REALTIME["cpu"]
        others = set(os.sched_getaffinity(0)) - {cpu}
        for tid in os.listdir(f"/proc/{self.proc.pid}/task"):
            with contextlib.suppress(OSError):
                if cpu >= 0 and others:
                    os.sched_setaffinity(int(tid), others)
                os.setpriority(os.PRIO_PROCESS, int(tid), EMULATOR_NICE)

    def close(self) -> None:
        if self.proc is not None:
            assert self.proc.stdin is not None and self.proc.stdout is not None
            self.proc.stdin.close()
            self.summary = self.proc.stdout.read().strip()
            print("  " + self.summary)
            self.proc.wait(timeout=10)
        if self.emu is not None:
            self.emu.close()
