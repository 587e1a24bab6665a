"""Profile: where the rig's 1 kHz tick spends its compute time, section by section (issue 13).

The production session (``run_session`` with a :class:`~exo_cli.rig.plant.RigPlant`, the
emulator in another process over python-can ``udp_multicast``, the IMU over a pseudo-terminal,
the rig file's ``[realtime]`` settings: SCHED_FIFO 80, memory locked), set up exactly as
``benchmarks/bench_rig_loop.py`` does (its emulator, overrides and bench-only timeouts are
imported from there). Two runs back to back, so that both meet about the same machine:

1. ``plain``: nothing instrumented; the tick compute (the loop's own /timing record) is the
   reference.
2. ``profiled``: every section of the tick wrapped in ``time.perf_counter_ns`` and summed per
   tick: the CAN drain (each ``bus.recv`` split into the frames that came back, by kind, and the
   last, empty one; the decode), the IMU poll, the supervisor, the controller, the command
   (the frame codec, ``can.Message``, ``bus.send``), the row record. Each section's median and
   p99 over the ticks, and its share of the mean compute. The CAN drain and the IMU poll run in
   ``plant.prefetch``, which the clock calls as it wakes, before the deadline (outside the
   compute); ``plant.read`` drains the bus again only when the reply to the last command was
   not in yet. The wrappers themselves cost a little
   (measured here and printed); the profiled run's compute is therefore larger than the plain
   one's by about that times the wrapped calls per tick.

As root the script runs itself in a loopback-only network namespace (as the benchmark does:
udp_multicast then never touches the network card). Not a test; prints figures. Timing on a
shared machine is noisy: the load average is printed before each run.

Usage: ``python benchmarks/profile_tick.py [--seconds 20] [--priority 80] [--cpu -1]
[--netns auto|no]``
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_rig_loop as brl  # the benchmark's emulator and set-up, shared

#: sections in display order: (key, label, parent key or "")
SECTIONS = [
    ("prefetch", "plant.prefetch (before the deadline)", ""),
    ("can_poll", "  CAN drain (DriveLink.poll)", "prefetch"),
    ("recv_frame", "    bus.recv -> a frame", "can_poll"),
    ("recv_none", "    bus.recv -> nothing (the last)", "can_poll"),
    ("handle", "    decode and store (_handle)", "can_poll"),
    ("imu_poll", "  IMU poll (ImuReader.poll)", "prefetch"),
    ("read", "plant.read (at the deadline)", ""),
    ("read_poll", "  CAN drain again (reply not in)", "read"),
    ("tare", "tare.apply", ""),
    ("check", "supervisor.check", ""),
    ("step", "controller.step", ""),
    ("command", "plant.command (all of it)", ""),
    ("send", "  DriveLink.send", "command"),
    ("encode", "    FrameCodec.encode", "send"),
    ("message", "    can.Message(...)", "send"),
    ("bus_send", "    bus.send", "send"),
    ("note", "supervisor.note", ""),
    ("record", "record (the row)", ""),
]


class Profile:
    """Per-tick sums of each section (ns) and the frame counts."""

    def __init__(self, n: int) -> None:
        self.n = n
        #: the current tick (set by the clock's wait); slot n, outside the loop (the receive
        #: and keep-alive threads' calls before the first tick and after the last), is left out
        self.k = n
        self.t = {key: np.zeros(n + 1, dtype=np.int64) for key, _, _ in SECTIONS}
        self.frames = {kind: np.zeros(n + 1, dtype=np.int32) for kind in ("status", "sensors", "own", "other", "none")}

    def timed(self, fn: Callable[..., Any], key: str) -> Callable[..., Any]:
        acc = self.t[key]
        ns = time.perf_counter_ns
        prof = self

        def wrapper(*a: Any, **kw: Any) -> Any:
            t0 = ns()
            try:
                return fn(*a, **kw)
            finally:
                acc[prof.k] += ns() - t0

        return wrapper

    def timed_recv(self, recv: Callable[..., Any], ids: dict[int, str]) -> Callable[..., Any]:
        """``bus.recv``, its time split by what it returned, frames counted by kind."""
        t_frame, t_none = self.t["recv_frame"], self.t["recv_none"]
        fr = self.frames
        ns = time.perf_counter_ns
        prof = self

        def wrapper(timeout: float | None = None) -> Any:
            t0 = ns()
            msg = recv(timeout)
            dt = ns() - t0
            k = prof.k
            if msg is None:
                t_none[k] += dt
                fr["none"][k] += 1
            else:
                t_frame[k] += dt
                fr[ids.get(msg.arbitration_id, "other")][k] += 1
            return msg

        return wrapper


def wrapper_cost_ns(n: int = 200_000) -> float:
    """What one wrapped call costs over the bare call (ns, best of 5)."""
    import timeit

    p = Profile(1)

    def f() -> None:
        return None

    w = p.timed(f, "read")
    bare = min(timeit.repeat(f, number=n, repeat=5)) / n
    wrapped = min(timeit.repeat(w, number=n, repeat=5)) / n
    return (wrapped - bare) * 1e9


def instrument(plant: Any, prof: Profile) -> Callable[[], None]:
    """Wrap the tick's sections; returns the function that undoes the class-level patches."""
    import exo_cli.run.loop as loop_mod
    from exo_cli.control.controller import Controller
    from exo_cli.run.tare import Tare
    from exo_cli.safety.supervisor import Supervisor

    link, imu = plant.link, plant.imu
    ids = {link.status_id: "status", link.sensors_id: "sensors", link.command_id: "own"}
    link.bus.recv = prof.timed_recv(link.bus.recv, ids)
    link.bus.send = prof.timed(link.bus.send, "bus_send")
    link._handle = prof.timed(link._handle, "handle")
    link._encode = prof.timed(link._encode, "encode")
    link._message = prof.timed(link._message, "message")
    poll = prof.timed(link.poll, "can_poll")
    in_read = [False]
    read_poll = prof.timed(poll, "read_poll")
    link.poll = lambda: read_poll() if in_read[0] else poll()
    link.send = prof.timed(link.send, "send")
    imu.poll = prof.timed(imu.poll, "imu_poll")
    plant.prefetch = prof.timed(plant.prefetch, "prefetch")
    read = prof.timed(plant.read, "read")

    def read_marked(sensors: Any) -> None:
        in_read[0] = True
        try:
            read(sensors)
        finally:
            in_read[0] = False

    plant.read = read_marked
    plant.command = prof.timed(plant.command, "command")
    safe_stop = plant.safe_stop

    def end_of_loop(b: int | None = None) -> None:
        if b is None:  # the loop's last call: what follows is no tick's
            prof.k = prof.n
        safe_stop(b)

    plant.safe_stop = end_of_loop
    saved = {
        (Supervisor, "check"): Supervisor.check,
        (Supervisor, "note"): Supervisor.note,
        (Controller, "step"): Controller.step,
        (Tare, "apply"): Tare.apply,
        (loop_mod, "record"): loop_mod.record,
    }
    keys = {"check": "check", "note": "note", "step": "step", "apply": "tare", "record": "record"}
    for (owner, name), fn in saved.items():
        setattr(owner, name, prof.timed(fn, keys[name]))

    def undo() -> None:
        for (owner, name), fn in saved.items():
            setattr(owner, name, fn)

    return undo


def tick_clock(prof: Profile | None) -> type:
    """The production RealTimeClock, telling the profile which tick is running."""
    from exo_cli.run.clock import RealTimeClock

    class TickClock(RealTimeClock):
        def wait(self, k: int, early: Any = None) -> float:
            if prof is not None:  # the prefetch, called in the wait, is this tick's
                prof.k = k if k < prof.n else prof.n
            return super().wait(k, early)

    return TickClock


def run(ov: dict[str, Any], out: Path, profiled: bool) -> tuple[np.ndarray, Profile | None, str]:
    """One session against a fresh emulator process; the compute of every tick (s)."""
    import exo_cli.run.session as session
    from exo_cli.protocol import load_protocol
    from exo_cli.rig.config import CanConfig, ImuConfig, LimitsConfig, RealtimeConfig, RigConfig, RigFile
    from exo_cli.rig.plant import RigPlant
    from exo_cli.run.session import SessionOptions, run_session

    emu = brl.Emulator("process", ov)
    try:
        proto = load_protocol(brl.PROTOCOL, overrides=ov)
        safety = dataclasses.replace(proto.body.safety, max_counter_lag=255)  # as the benchmark (its docstring)
        proto = dataclasses.replace(proto, body=dataclasses.replace(proto.body, safety=safety))
        subj = proto.subject("S1")
        rt = brl.REALTIME
        cfg = RigConfig(
            can=CanConfig(interface=emu.interface, channel=emu.channel),
            imu=ImuConfig(port=emu.imu_port),
            limits=LimitsConfig(drive_timeout_s=1.0, imu_timeout_s=1.0),
            realtime=RealtimeConfig(priority=rt["priority"], cpu=rt["cpu"], lock_memory=rt["lock"]),
        )
        rig = RigFile(path=out / "profile-rig.toml", text="(built in profile_tick.py)", config=cfg)
        plant = RigPlant(rig, proto.body.safety, proto.body.timing)
        plant.open()
        prof = Profile(proto.body.timing.n_ticks + 1) if profiled else None
        undo = instrument(plant, prof) if prof is not None else (lambda: None)
        saved = session.RealTimeClock  # type: ignore[attr-defined]
        session.RealTimeClock = tick_clock(prof)  # type: ignore[attr-defined]
        try:
            res = run_session(proto, [subj], SessionOptions(out=out, force=True), plant=plant)
        finally:
            session.RealTimeClock = saved  # type: ignore[attr-defined]
            undo()
            plant.close()
        o = res.outcomes[0]
        _, compute, _ = brl.read_timing(o.path, int(o.rows))
        status = o.status if o.status == "complete" else f"{o.status}: {o.reason}"
    finally:
        emu.close()
    return compute, prof, f"{status}; {emu.summary}"


def us(ns: float) -> str:
    return f"{ns / 1e3:8.1f}"


def report(plain: np.ndarray, compute: np.ndarray, prof: Profile, wrap_ns: float) -> None:
    n = min(compute.size, prof.n)
    # the ticks of the run proper: the drive enabled from the end of the tare on; all of them
    sl = slice(0, n)
    mean_compute = float(np.mean(compute[sl])) * 1e9
    print(
        f"\ntick compute (the loop's /timing): plain run median {np.median(plain) * 1e6:.0f} us, "
        f"p99 {np.percentile(plain, 99) * 1e6:.0f} us; profiled run median {np.median(compute) * 1e6:.0f} us, "
        f"p99 {np.percentile(compute, 99) * 1e6:.0f} us, mean {mean_compute / 1e3:.0f} us"
    )
    print(f"one wrapped call costs about {wrap_ns:.0f} ns more than the bare call (already inside each figure)")
    print(f"\n{'section':40s}{'median us':>10s}{'p99 us':>10s}{'mean us':>10s}{'of mean compute':>17s}")
    before = {"prefetch"}  # the prefetch and what is inside it run before the deadline
    for key, _, parent in SECTIONS:
        if parent in before:
            before.add(key)
    for key, label, _parent in SECTIONS:
        x = prof.t[key][sl].astype(np.float64)
        share = "(before it)" if key in before else f"{100 * float(np.mean(x)) / mean_compute:.0f} %"
        print(
            f"{label:40s}{us(float(np.median(x))):>10s}{us(float(np.percentile(x, 99))):>10s}"
            f"{us(float(np.mean(x))):>10s}{share:>17s}"
        )
    # the sections inside the compute (the prefetch runs before the deadline, outside it)
    tops = [k for k, _, p in SECTIONS if not p and k != "prefetch"]
    rest = compute[sl] * 1e9 - sum(prof.t[k][sl] for k in tops)
    print(
        f"{'rest of the tick (loop code, wrappers)':40s}{us(float(np.median(rest))):>10s}"
        f"{us(float(np.percentile(rest, 99))):>10s}{us(float(np.mean(rest))):>10s}"
        f"{100 * float(np.mean(rest)) / mean_compute:16.0f} %"
    )
    print("\nCAN frames per tick (mean; share of ticks with more than one):")
    for kind in ("status", "sensors", "own", "other", "none"):
        f = prof.frames[kind][sl]
        print(f"  {kind:10s} {float(np.mean(f)):5.2f}   {100 * float(np.mean(f > 1)):5.1f} %")
    frames = sum(prof.frames[k][sl] for k in ("status", "sensors", "own", "other"))
    per = prof.t["recv_frame"][sl].sum() / max(1, int(frames.sum()))
    per_none = prof.t["recv_none"][sl].sum() / max(1, int(prof.frames["none"][sl].sum()))
    handled = prof.t["handle"][sl].sum() / max(1, int(frames.sum()))
    print(
        f"per frame: bus.recv {per / 1e3:.1f} us, _handle {handled / 1e3:.1f} us; "
        f"per empty bus.recv {per_none / 1e3:.1f} us"
    )


def reexec_in_netns() -> int | None:
    """This script again in a loopback-only network namespace (as bench_rig_loop.py)."""
    import shutil

    if os.geteuid() != 0 or not shutil.which("unshare") or not shutil.which("ip"):
        return None
    setup = brl.NETNS_SETUP
    args = " ".join(f"'{a}'" for a in [sys.executable, __file__, *sys.argv[1:], "--netns", "no"])
    return subprocess.call(["unshare", "--net", "sh", "-c", f"{setup} && exec {args}"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority of the loop (0: normal)")
    ap.add_argument("--cpu", type=int, default=-1, help="the CPU of the loop (-1: any)")
    ap.add_argument("--no-lock", action="store_true", help="do not lock memory")
    ap.add_argument("--netns", choices=("auto", "no"), default="auto")
    ap.add_argument(
        "--can",
        choices=("udp_multicast", "exo_unix", "both"),
        default="both",
        help="python-can interface to the emulator process (both: one pair of runs each, alternated)",
    )
    ap.add_argument(
        "--plain-only",
        action="store_true",
        help="only the uninstrumented run: its tick compute median / p99 (for A/B rounds from a shell)",
    )
    args = ap.parse_args()
    if args.netns == "auto" and not brl.in_netns():
        rc = reexec_in_netns()
        if rc is not None:
            return rc
        print("note: not root (or no unshare/ip): udp_multicast runs over the machine's network route")
    brl.REALTIME.update(priority=args.priority, cpu=args.cpu, lock=not args.no_lock)
    ov = brl.overrides(args.seconds)
    wrap_ns = wrapper_cost_ns()
    links = ["udp_multicast", "exo_unix"] if args.can == "both" else [args.can]
    results: dict[tuple[str, str], tuple[np.ndarray, Profile | None, str]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for link in links:
            brl.CAN_LINK.update(interface=link)
            for name in ("plain",) if args.plain_only else ("plain", "profiled"):
                load = os.getloadavg()
                print(
                    f"- {link}, {name} run, {args.seconds:g} s, load average {load[0]:.1f} / {load[1]:.1f} ...",
                    flush=True,
                )
                results[(link, name)] = run(ov, Path(tmp) / f"{link}-{name}", profiled=name == "profiled")
                print(f"  {results[(link, name)][2]}")
    rt = brl.REALTIME
    if args.plain_only:
        for link in links:
            c = results[(link, "plain")][0]
            print(
                f"PLAIN {link}: tick compute median {np.median(c) * 1e6:.0f} us, "
                f"p99 {np.percentile(c, 99) * 1e6:.0f} us, p99.9 {np.percentile(c, 99.9) * 1e6:.0f} us, "
                f"{c.size} ticks"
            )
        return 0
    for link in links:
        plain, _, _ = results[(link, "plain")]
        compute, prof, _ = results[(link, "profiled")]
        assert prof is not None
        print(
            f"\n=== {link}: emulator in another process{' (loopback-only namespace)' if brl.in_netns() else ''}, "
            f"loop at {'SCHED_FIFO ' + str(rt['priority']) if rt['priority'] else 'normal scheduling'}, "
            f"{'CPU ' + str(rt['cpu']) if rt['cpu'] >= 0 else 'any CPU'}, {os.cpu_count()} CPUs"
        )
        report(plain, compute, prof, wrap_ns)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
