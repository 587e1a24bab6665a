"""The emulated link's own delays, counted in the emulator's physics ticks, on the wall clock.

Usage: ``python benchmarks/emulator_link_ticks.py [SECONDS]`` (default 10).

A :class:`~exo_cli.rig.emulator.RigEmulator` in a child process (its threads, on an ``exo_unix``
channel and a pseudo-terminal, as ``exo emulate-rig``) and a bare 1 kHz host in this process
(``DriveLink.poll`` + ``ImuReader.poll`` at the start of each tick, then one DriveCommand), as
``exo run-trial --plant rig`` ticks. The
emulator is instrumented to number its physics ticks; for each host tick n it counts

* sensor: how many physics ticks older the drive snapshot the host read at tick n is than the
  last physics tick before that read (the subject's clock the IMU reports at tick n, as the
  simulated plant's IMU reports the sim time of tick n): ``inherent_link_delays``' sensor part;
* command: how many physics ticks after that last one the first tick that applied command n
  came, less one (the simulated plant applies command n from tick n's time on): its command part.

Medians and the spread over the run, with the load average; the sum is the inherent round trip.
Depends on the wall clock and the machine's load: a benchmark, not a test
(``tests/rig/test_rig_emulator_delays.py`` checks the same tick structure on a fake clock).
"""

from __future__ import annotations

import bisect
import os
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _emulator(channel: str, ports: Any, stop: Any, out: Any) -> None:
    """The child process: the instrumented emulator, its records sent back at the end."""
    import can

    from exo_cli.protocol import load_protocol
    from exo_cli.rig.emulator import RigEmulator

    class Counting(RigEmulator):
        """Numbers the physics ticks: when each published its snapshot, which snapshot each
        reply carried, which command each tick applied (commands by the host's send index,
        unwrapped from the 8-bit counter)."""

        def __init__(self, *a: Any, **k: Any) -> None:
            super().__init__(*a, **k)
            self.tick_times: list[float] = []
            self.snap_tick = -1
            self.received = -1
            self.reply_snap: dict[int, int] = {}  # command index -> physics tick of the snapshot sent
            self.first_applied: dict[int, int] = {}  # command index -> first physics tick that had it

        def _on_command(self, now: float, mode: int, vel: float, cur: float, counter: int) -> None:
            self.received += (counter - self.received) & 0xFF
            super()._on_command(now, mode, vel, cur, counter)

        def _physics_tick(self, now: float, wall_ticks: int) -> None:
            super()._physics_tick(now, wall_ticks)
            k = len(self.tick_times)
            self.first_applied.setdefault(self.received, k)
            self.snap_tick = k
            self.tick_times.append(time.perf_counter())

        def _reply(self) -> None:
            self.reply_snap[self.received] = self.snap_tick
            super()._reply()

    proto = load_protocol(ROOT / "protocols" / "stoop-8s.toml")
    emu = Counting(can.Bus(interface="exo_unix", channel=channel), proto, proto.subject("S1"), own_bus=True)
    emu.start()
    ports.put(emu.imu_port)
    stop.wait()
    emu.close()
    out.put((emu.tick_times, emu.reply_snap, emu.first_applied, emu.stats.overruns))


def main(argv: list[str]) -> int:
    import multiprocessing as mp

    import can

    from exo_cli.rig.drive import DriveLink
    from exo_cli.rig.emulator import inherent_link_delays
    from exo_cli.rig.imu import ImuReader, open_serial

    seconds = float(argv[0]) if argv else 10.0
    channel = f"ticks-{uuid.uuid4().hex[:8]}"
    ctx = mp.get_context("spawn")
    ports, out, stop = ctx.Queue(), ctx.Queue(), ctx.Event()
    child = ctx.Process(target=_emulator, args=(channel, ports, stop, out), daemon=True)
    child.start()
    port = ports.get(timeout=30)
    link = DriveLink(can.Bus(interface="exo_unix", channel=channel))
    imu = ImuReader(open_serial(port, 921600))
    link.start()
    imu.start()
    time.sleep(0.2)
    link.take_over()
    imu.take_over()
    dt = 1e-3
    reads: list[tuple[float, int, int]] = []  # (poll time, index of the command echoed, index sent)
    failed = 0
    deadline = time.perf_counter()
    n_ticks = int(seconds / dt)
    try:
        for n in range(n_ticks):
            deadline += dt
            rest = deadline - time.perf_counter()
            if rest > 0:
                time.sleep(rest)
            t_poll = time.perf_counter()
            link.poll()
            imu.poll()
            st = link.status
            mode = 0 if n < 3 else 1  # re-arm, then velocity mode at rest
            if link.send(mode, 0.0, 0.0) < 0:
                failed += 1  # the counter is spent all the same (DriveLink.send)
            if st is not None and n > 200:
                echoed = n - 1 - ((n - 1 - st[4]) & 0xFF)  # the latest command index with that counter
                reads.append((t_poll, echoed, n))
    finally:
        link.close()
        imu.close()
        stop.set()
    times, reply_snap, first_applied, overruns = out.get(timeout=30)
    child.join(timeout=10)
    sensor, command = [], []
    for t_poll, echo, c in reads:
        last = bisect.bisect_left(times, t_poll) - 1  # the last physics tick before the poll
        snap = reply_snap.get(echo)
        applied = first_applied.get(c)
        if last < 0 or snap is None or applied is None:
            continue
        sensor.append(last - snap)
        command.append(applied - last - 1)
    s, c = np.asarray(sensor), np.asarray(command)
    inh_c, inh_s = inherent_link_delays(dt)
    print(
        f"load average {os.getloadavg()[0]:.2f} (2 cores, shared); {len(s)} host ticks of {n_ticks} counted,"
        f" {failed} sends failed, {overruns} emulator resynchronisations"
    )
    for name, x, expect in (("sensor", s, inh_s), ("command", c, inh_c), ("round trip", s + c, inh_s + inh_c)):
        values, counts = np.unique(x, return_counts=True)
        spread = ", ".join(f"{v}: {100 * k / len(x):.1f} %" for v, k in zip(values, counts, strict=True) if k > 0)
        print(
            f"{name:>10}: median {np.median(x):.0f} ticks ({1e3 * dt * np.median(x):.1f} ms), "
            f"mean {np.mean(x):.3f} ticks; inherent_link_delays {expect / dt:.0f}; ({spread})"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
