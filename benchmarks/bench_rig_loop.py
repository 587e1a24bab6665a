"""Benchmark: the rig's 1 kHz control loop against the rig emulator, judged against the machine's
own floor measured in the same run (issue 13).

The floor is ``cyclictest`` (rt-tests) at the loop's priority (``--priority``, default the rig
file's 80, SCHED_FIFO; memory locked): one thread waking on absolute 1 ms deadlines, doing
nothing. Then the production loop, with the same ``[realtime]`` settings applied to it, against
the emulator in another process. Every figure is printed as the loop's minus the floor's (or
over it), against issue 13's targets: lateness p99 <= floor + 150 us, p99.9 <= floor + 500 us,
ticks later than 1 ms per 10 000 <= floor + 2, tick compute p99 <= 150 us, mean rate within
0.05 % of 1 kHz. cyclictest skips the periods a stall swallowed while the loop runs every missed
tick, so the late ticks are also given counted its way (runs of late ticks, once each).

The LSL outlet (issue 14): ``--pairs N`` runs the production loop without and with the trial's
LSL outlet (``SessionOptions(stream=True)``: the outlet lives in the writer process and pushes
each drain's rows there), alternated N times so that each pair meets about the same machine,
with a receiver in another process pulling every sample (``--serve-inlet``). Per pair: ticks
later than 1 ms per 10 000 without and with (target: within 1 of each other) and tick compute
p99 without and with (target: within 10 us). LSL is kept to this machine (``LSLAPICFG``:
tests/stream/lsl_api_local.cfg unless set). The floor table is the first pair's loop without
the outlet.

Whole runs a minute apart differ on a shared machine by more than those targets, so
``--ab-blocks N`` measures the outlet within one trial instead (and runs only that): one
emulator, one receiver (``--serve-receiver``, there for the whole trial) and the same realtime
settings throughout, the trial cut into ``--segment-s`` segments in which the writer process's
outlet is open (arm B) or closed (A, and A': A under another name, the A/A control that shows
the method's noise floor), in mirrored blocks of six (``A A' B B A' A``, the arms' places rotated
from block to block: see ``toggle_schedule``), the first ``--guard-s`` of each segment left out
(the switch, and the receiver finding the new outlet). Printed: each arm's ticks, late ticks
(count, per 10 000 with its Poisson interval), tick compute p99, the machine's CPU busy share
(/proc/stat, every CPU) and the CPU time of the loop's process, the writer process and the
receiver (what the outlet costs, resolved where the timing is not), and the median of the
per-block differences B - A and A' - A with 95 % bootstrap intervals over the blocks
(``scipy.stats.bootstrap``), against issue 14's targets.

As root, the benchmark runs itself in a loopback-only network namespace (``unshare --net``, the
multicast route on ``lo``; ``--netns no`` to stay): udp_multicast on a machine with a network
route hands every frame to the network card too, which on a virtual machine costs each send tens
to hundreds of microseconds (``benchmarks/bench_can_interfaces.py`` measures both).

Older columns, kept (not with ``--quick``; one pair without and with the outlet unless
``--pairs`` says otherwise):

The real path: ``run_session`` with a :class:`~exo_cli.rig.plant.RigPlant` (CAN over python-can,
the IMU over a pseudo-terminal), so the loop is ``ControlLoop`` with its ``RealTimeClock``
(absolute deadlines, sleep then a 0.3 ms spin, the plant's prefetch of its inputs on waking,
the garbage collector frozen, the file written by the writer thread). For every tick its
lateness against its deadline t0 + k dt (the loop's own /timing record). Then, in the same run, three baselines:

- the same session with the trial writer in a thread of the loop's process (``writer="thread"``,
  the design before the writer process: h5py keeps the interpreter lock about 1.5 ms per flush);
- the same session with the clock swapped for a naive ``time.sleep(dt)`` after each tick (what
  peers.md warns about);
- the machine's floor: the same ``RealTimeClock`` pacing an empty tick (no plant, no emulator,
  no writer) for as long. No loop in this process can be more punctual than this.

and the figures side by side:

    median, p99 (target <= 200 us), p99.9 (<= 500 us), ticks later than 1 ms (<= 1 in 10 000),
    mean rate against 1 kHz (within 0.05 %)

The emulator runs in another process by default (``--emulator process``: python-can
``udp_multicast``, as a real drive is another computer) or in this one (``--emulator thread``:
python-can ``virtual``, sharing the interpreter lock). With ``--probe`` a stall probe (one
sleeping process per CPU, ``exo_cli.rig.stall_probe``) measures how long the machine itself stood
still meanwhile, and late ticks are split into those a machine stall explains and the rest.

So that a 60 s run measures timing instead of ending at the first machine freeze (a safety
stop is the right answer to one, and the fault tests show it), the host's drive and IMU
timeouts are 1 s here and the counter_echo lag check is out of reach (255: after a long freeze
the loop runs its missed ticks back to back, and an emulator in this process answers them late),
set in code because the rig file and the protocol refuse such values; the emulator's watchdog
is 1 s, and the drive-not-following check needs 5 s of error (a freeze longer than its 0.1 s
stopped a run).  Everything else is the production path. Not a test; prints figures.

Usage: ``python benchmarks/bench_rig_loop.py [--seconds 60] [--emulator process|thread] [--quick]
[--pairs N] [--ab-blocks N [--segment-s 6] [--guard-s 1]] [--priority 80] [--cpu -1] [--no-lock] [--probe]
[--netns auto|no]`` (``--quick``:
cyclictest, the production loop and the empty tick only, plus the loop with the outlet when
``--pairs`` is given; ``--cpu N`` pins the loop, and moves the emulator and the receiver off N).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from exo_cli.rig.machine import (
    LOOP_COMPUTE_P99_S,
    LOOP_LATE_OVER_FLOOR_PER_10K,
    LOOP_P99_OVER_FLOOR_S,
    LOOP_P999_OVER_FLOOR_S,
    LOOP_RATE_TOLERANCE,
    Floor,
    late_episodes_1ms,
)
from exo_cli.stream.lsl import LslSink, StreamSpec

ROOT = Path(__file__).resolve().parents[1]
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


# --- the emulator in another process --------------------------------------------------------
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
                    __file__,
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


# --- the clocks ------------------------------------------------------------------------------
def recording_clock() -> type:
    """The production RealTimeClock, remembering its t0 (to place ticks on the probe's clock)."""
    from exo_cli.run.clock import RealTimeClock

    class RecordingClock(RealTimeClock):
        started: ClassVar[list[float]] = []

        def start(self) -> None:
            super().start()
            RecordingClock.started.append(self.t0_ns * 1e-9)

    return RecordingClock


class NaiveSleepClock:
    """The naive loop: ``time.sleep(dt)`` after each tick, no deadline; lateness still measured
    against the absolute deadlines t0 + k dt."""

    realtime = True
    started: ClassVar[list[float]] = []

    early_s = 0.0  #: the plant's prefetch runs in the tick here (a naive loop has no slack)

    def __init__(self, rate_hz: float, spin_s: float = 0.0) -> None:
        self.dt = 1.0 / rate_hz
        self.t0 = 0.0

    def start(self) -> None:
        self.t0 = time.perf_counter()
        NaiveSleepClock.started.append(self.t0)

    def now_s(self) -> float:
        return time.perf_counter() - self.t0

    def wait(self, k: int, early: Any = None) -> float:
        if k:
            time.sleep(self.dt)
        if early is not None:
            early()
        return max(0.0, time.perf_counter() - (self.t0 + k * self.dt))


# --- the receiver of the LSL outlet ---------------------------------------------------------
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


def serve_inlet(name: str) -> int:
    """A receiver in its own process (LabRecorder's part): every sample of ``name`` until the
    stream ends; prints how many arrived."""
    from exo_cli.stream.clock import import_pylsl

    off_loop_cpu()  # before pylsl starts its threads: they inherit the affinity
    pylsl = import_pylsl()
    found = pylsl.resolve_byprop("name", name, timeout=60)
    if not found:
        print("inlet: no stream", flush=True)
        return 1
    inlet = pylsl.StreamInlet(found[0], max_buflen=60, recover=False)
    inlet.open_stream(timeout=10)
    n = 0
    try:  # pulls that do not wait: pylsl drops what a pull had gathered when the outlet goes away
        while True:
            _, ts = inlet.pull_chunk(timeout=0.0, max_samples=100_000)
            n += len(ts)
            if not ts:
                time.sleep(0.02)
    except pylsl.util.LostError:
        pass
    print(f"inlet: {n} samples received", flush=True)
    return 0


# --- one run ---------------------------------------------------------------------------------
def run_once(
    emu: Emulator,
    ov: dict[str, Any],
    clock_cls: Any,
    out: Path,
    probe: Any,
    writer: str = "auto",
    stream: bool = False,
    inlet: bool = True,
) -> dict[str, Any]:
    import exo_cli.run.session as session
    from exo_cli.protocol import load_protocol
    from exo_cli.rig.config import CanConfig, ImuConfig, LimitsConfig, RealtimeConfig, RigConfig, RigFile
    from exo_cli.rig.plant import RigPlant
    from exo_cli.run.session import SessionOptions, run_session

    proto = load_protocol(PROTOCOL, overrides=ov)
    # out of reach of a machine freeze: see the module docstring (validation would refuse 255)
    safety = dataclasses.replace(proto.body.safety, max_counter_lag=255)
    proto = dataclasses.replace(proto, body=dataclasses.replace(proto.body, safety=safety))
    subj = proto.subject("S1")
    cfg = RigConfig(
        can=CanConfig(interface=emu.interface, channel=emu.channel),
        imu=ImuConfig(port=emu.imu_port),
        limits=LimitsConfig(drive_timeout_s=1.0, imu_timeout_s=1.0),  # built in code: see the docstring
        realtime=RealtimeConfig(priority=REALTIME["priority"], cpu=REALTIME["cpu"], lock_memory=REALTIME["lock"]),
    )
    rig = RigFile(path=out / "bench-rig.toml", text="(built in bench_rig_loop.py)", config=cfg)
    plant = RigPlant(rig, proto.body.safety, proto.body.timing)
    plant.open()
    saved = session.RealTimeClock  # type: ignore[attr-defined]
    session.RealTimeClock = clock_cls  # type: ignore[attr-defined]
    receiver = None
    if stream and inlet:
        cmd = [sys.executable, __file__, "--serve-inlet", f"exo-{proto.name}-{subj.id}", "--cpu", str(REALTIME["cpu"])]
        receiver = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    # no stream_wait_s: the loop starts as promptly as without the outlet (a delay between opening
    # the rig and the first enable changes what the emulator does); the receiver joins a moment
    # after the start (what it received is printed against the file's rows)
    opts = SessionOptions(out=out, force=True, writer=writer, stream=stream)
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    res = None
    inlet = ""
    try:
        res = run_session(proto, [subj], opts, plant=plant)
    finally:
        session.RealTimeClock = saved  # type: ignore[attr-defined]
        plant.close()
        if receiver is not None:
            assert receiver.stdout is not None
            try:
                receiver.wait(timeout=30)
            except subprocess.TimeoutExpired:
                receiver.kill()
                receiver.wait()
            rows = res.outcomes[0].rows if res else "?"
            inlet = (receiver.stdout.read().strip() or "inlet: no output") + f" (of {rows} rows in the file)"
            print("  " + inlet)
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    assert res is not None
    o = res.outcomes[0]
    period, compute, late, pre = read_timing(o.path, int(o.rows), ("period", "compute", "lateness", "prefetch"))
    n = late.size
    t0 = clock_cls.started[-1]
    dt = 1.0 / proto.body.timing.rate_hz
    deadlines = t0 + np.arange(n) * dt
    attrs = {k: v for k, v in (res.loop.timing or {}).items()}
    applied = rt_applied(o.path)
    return summarise(late, period, compute, deadlines, t0, dt, probe) | {
        "status": o.status,
        "reason": o.reason,
        "realtime": applied or attrs,
        "cpu_s": (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime),
        "inlet": inlet,
        "path": str(o.path),
        "prefetch_median": float(np.median(pre)),
        "prefetch_p99": float(np.percentile(pre, 99)),
    }


def read_timing(
    path: Path, rows: int, keys: tuple[str, ...] = ("period", "compute", "lateness")
) -> tuple[np.ndarray, ...]:
    """Every tick's ``keys`` of the trial file's /timing (s; period, compute and lateness unless
    told): the session's ring holds only the last RING_ROWS rows (32 768, less than a 60 s run)."""
    from exo_cli.trial.reader import load_trial

    tim = load_trial(path).timing
    if tim is None:
        raise SystemExit(f"{path}: the trial file has no /timing group")
    return tuple(np.asarray(tim[k], dtype=np.float64)[:rows] for k in keys)


def rt_applied(path: Path) -> dict[str, Any]:
    """The realtime_* attributes the loop recorded in the trial file."""
    from exo_cli.trial.reader import load_trial

    try:
        return {k: v for k, v in load_trial(path).timing_attrs.items() if k.startswith("realtime_")}
    except Exception:
        return {}


def run_floor(seconds: float, probe: Any) -> dict[str, Any]:
    """The machine's floor: the production clock pacing an empty tick, nothing else running."""
    import gc

    from exo_cli.run import realtime
    from exo_cli.run.clock import RealTimeClock

    n = int(seconds * 1000)
    clock = RealTimeClock(1000.0)
    late = np.zeros(n)
    start = np.zeros(n)
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    gc.collect()
    gc.disable()
    rt = realtime.apply(
        REALTIME["priority"], REALTIME["cpu"], REALTIME["lock"], spin_s=clock.spin_ns * 1e-9, cpu_dma_latency_us=0
    )
    try:
        clock.start()
        for k in range(n):
            late[k] = clock.wait(k)
            start[k] = clock.now_s()
    finally:
        rt.restore()
        gc.enable()
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    period = np.diff(start, prepend=start[0] - 1e-3)
    t0 = clock.t0_ns * 1e-9
    deadlines = t0 + np.arange(n) * 1e-3
    out = summarise(late, period, np.zeros(n), deadlines, t0, 1e-3, probe)
    cpu_s = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    return out | {"status": "complete", "reason": "", "cpu_s": cpu_s, "realtime": rt.attrs()}


def summarise(
    late: np.ndarray, period: np.ndarray, compute: np.ndarray, deadlines: np.ndarray, t0: float, dt: float, probe: Any
) -> dict[str, Any]:
    """The figures of one run, and which late ticks a machine stall explains."""
    n = late.size
    explained = 0
    longest = probe.longest(t0, deadlines[-1] + late[-1])
    for k in np.flatnonzero(late > 1e-3):
        if late[k] > 2 * longest:  # no stall was half that long (the naive loop's drift)
            continue
        start = deadlines[k] + late[k]
        if probe.longest(start - 10 * late[k] - 0.005, start) >= 0.5 * late[k]:
            explained += 1
    wall = deadlines[-1] + late[-1] - t0
    # the ticks clear of the machine: no CPU stalled for more than 2 ms from 2 ms before the
    # tick's deadline back to CLEAR_S before it (the loop catches up within that)
    clear = np.ones(n, dtype=bool)
    for a, b in probe.overlapping(t0 - CLEAR_S, t0 + wall + 0.01):
        if b - a > 0.002:
            k0 = max(0, int((a - 0.002 - t0) / dt))
            k1 = min(n, int((b + CLEAR_S - t0) / dt) + 1)
            clear[k0:k1] = False
    lc = late[clear] if clear.any() else np.zeros(1)
    return {
        "clear_ticks": int(clear.sum()),
        "clear_median": float(np.median(lc)),
        "clear_p99": float(np.percentile(lc, 99)),
        "clear_p999": float(np.percentile(lc, 99.9)),
        "clear_late_1ms": int(np.count_nonzero(lc > 1e-3)),
        "ticks": n,
        "median": float(np.median(late)),
        "p99": float(np.percentile(late, 99)),
        "p999": float(np.percentile(late, 99.9)),
        "max": float(late.max()),
        "late_1ms": int(np.count_nonzero(late > 1e-3)),
        "late_1ms_explained": explained,
        "late_episodes": late_episodes_1ms(late),
        "rate_hz": (n - 1) / float(np.sum(period[1:])),
        "compute_median": float(np.median(compute)),
        "compute_p99": float(np.percentile(compute, 99)),
        "wall_s": float(wall),
        "frozen_s": probe.frozen_s(t0, t0 + wall),
        "stalls_5ms": sum(1 for a, b in probe.overlapping(t0, t0 + wall) if b - a > 0.005),
    }


class NoProbe:
    """Stands in for the stall probe with ``--no-probe``: sees no stalls."""

    def __enter__(self) -> NoProbe:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def overlapping(self, t0: float, t1: float) -> list[tuple[float, float]]:
        return []

    def longest(self, t0: float, t1: float) -> float:
        return 0.0

    def frozen_s(self, t0: float, t1: float, less_s: float = 0.0) -> float:
        return 0.0


def fmt_us(x: float) -> str:
    return f"{x * 1e6:10.0f} us" if x < 0.1 else f"{x * 1e3:10.1f} ms"


COLUMNS = {
    "loop": "loop (production)",
    "stream": "with the LSL outlet",
    "thread": "writer in a thread",
    "naive": "naive sleep(dt)",
    "floor": "empty tick (floor)",
}


def column(name: str) -> str:
    """The heading of run ``name`` (``loop 2``: the second pair's loop without the outlet)."""
    base, _, k = name.partition(" ")
    return COLUMNS[base] + (f" #{k}" if k else "")


def report(results: dict[str, dict[str, Any]]) -> None:
    """One column per run; ratios of every baseline against the production loop."""
    names = list(results)
    loop = results["loop"]
    width = 22

    def row(label: str, cells: list[str], target: str = "") -> None:
        print(f"{label:30s}" + "".join(f"{c:>{width}s}" for c in cells) + f"   {target}")

    def ratio(key: str) -> None:
        cells = [f"{results[n][key] / loop[key]:.2f}x" if loop[key] > 0 else "-" for n in names]
        row("  against the loop", cells)

    print()
    row("", [column(n) for n in names], "target")
    for key, label, target in (
        ("median", "lateness median", ""),
        ("p99", "lateness p99", "<= 200 us"),
        ("p999", "lateness p99.9", "<= 500 us"),
        ("max", "lateness max", ""),
    ):
        row(label, [fmt_us(results[n][key]) for n in names], target)
        if key in ("p99", "p999"):
            ratio(key)
    per = {n: r["late_1ms"] / r["ticks"] * 1e4 for n, r in results.items()}
    row("later than 1 ms per 10 000", [f"{per[n]:.1f}" for n in names], "<= 1")
    row("  of which a machine stall", [f"{r['late_1ms_explained'] / r['ticks'] * 1e4:.1f}" for r in results.values()])
    row("mean rate (Hz)", [f"{r['rate_hz']:.3f}" for r in results.values()])
    row(
        "  off 1 kHz (%)",
        [f"{100.0 * (r['rate_hz'] - 1000.0) / 1000.0:+.4f}" for r in results.values()],
        "within 0.05 %",
    )
    row(
        "tick compute median / p99",
        [f"{r['compute_median'] * 1e6:.0f} / {r['compute_p99'] * 1e6:.0f} us" for r in results.values()],
    )
    row("CPU of this process", [f"{100 * r['cpu_s'] / r['wall_s']:.0f} %" for r in results.values()])
    row("machine frozen (all CPUs)", [f"{r['frozen_s'] * 1e3:.0f} ms" for r in results.values()])
    row("machine stalls > 5 ms", [str(r["stalls_5ms"]) for r in results.values()])
    print(f"\nticks clear of machine stalls (none over 2 ms from {CLEAR_S * 1e3:.0f} ms before the deadline on):")
    row("  clear ticks", [f"{r['clear_ticks']} of {r['ticks']}" for r in results.values()])
    for key, label, target in (
        ("clear_median", "  lateness median", ""),
        ("clear_p99", "  lateness p99", "<= 200 us"),
        ("clear_p999", "  lateness p99.9", "<= 500 us"),
    ):
        row(label, [fmt_us(results[n][key]) for n in names], target)
    row(
        "  later than 1 ms per 10 000",
        [f"{r['clear_late_1ms'] / max(r['clear_ticks'], 1) * 1e4:.1f}" for r in results.values()],
        "<= 1",
    )
    for n, r in results.items():
        if r["status"] != "complete":
            print(f"note: the {column(n)} run ended {r['status']}: {r['reason']}")
    floor = results.get("floor")
    if floor is not None and (floor["p99"] > 200e-6 or floor["late_1ms"] / floor["ticks"] * 1e4 > 1):
        print("note: an empty tick already misses the targets on this machine: it cannot host them.")


def us(x: float) -> str:
    return f"{x * 1e6:.0f} us"


def report_against_floor(loop: dict[str, Any], floor: Floor, py_floor: dict[str, Any] | None) -> bool:
    """The issue-13 table: the loop's figures minus (or over) cyclictest's of the same run; True
    when every target is met."""
    w = 20
    per = 1e4 * loop["late_1ms"] / loop["ticks"]
    episodes = 1e4 * loop["late_episodes"] / loop["ticks"]
    f_per = floor.late_per_10k
    rate_off = (loop["rate_hz"] - 1000.0) / 1000.0
    py = py_floor or {}
    rows = [
        (
            "lateness median",
            us(floor.median_s),
            us(loop["median"]),
            f"{(loop['median'] - floor.median_s) * 1e6:+.0f} us",
            "",
            None,
            us(py["median"]) if py else "",
        ),
        (
            "lateness p99",
            us(floor.p99_s),
            us(loop["p99"]),
            f"{(loop['p99'] - floor.p99_s) * 1e6:+.0f} us",
            f"<= +{LOOP_P99_OVER_FLOOR_S * 1e6:.0f} us",
            loop["p99"] - floor.p99_s <= LOOP_P99_OVER_FLOOR_S,
            us(py["p99"]) if py else "",
        ),
        (
            "lateness p99.9",
            us(floor.p999_s),
            us(loop["p999"]),
            f"{(loop['p999'] - floor.p999_s) * 1e6:+.0f} us",
            f"<= +{LOOP_P999_OVER_FLOOR_S * 1e6:.0f} us",
            loop["p999"] - floor.p999_s <= LOOP_P999_OVER_FLOOR_S,
            us(py["p999"]) if py else "",
        ),
        (
            "lateness max",
            us(floor.max_s),
            us(loop["max"]),
            f"{loop['max'] / floor.max_s:.2f}x" if floor.max_s else "-",
            "",
            None,
            us(py["max"]) if py else "",
        ),
        (
            "later than 1 ms / 10 000",
            f"{f_per:.1f}",
            f"{per:.1f}",
            f"{per - f_per:+.1f}",
            f"<= +{LOOP_LATE_OVER_FLOOR_PER_10K:g}",
            per - f_per <= LOOP_LATE_OVER_FLOOR_PER_10K,
            f"{1e4 * py['late_1ms'] / py['ticks']:.1f}" if py else "",
        ),
        (
            "  counted as cyclictest",
            f"{f_per:.1f}",
            f"{episodes:.1f}",
            f"{episodes - f_per:+.1f}",
            "(runs of late ticks once)",
            None,
            f"{1e4 * py['late_episodes'] / py['ticks']:.1f}" if py else "",
        ),
        ("tick compute median", "-", us(loop["compute_median"]), "", "", None, ""),
        (
            "  inputs' prefetch p50/p99",
            "-",
            f"{loop.get('prefetch_median', 0.0) * 1e6:.0f} / {loop.get('prefetch_p99', 0.0) * 1e6:.0f} us",
            "",
            "(before the deadline)",
            None,
            "",
        ),
        (
            "tick compute p99",
            "-",
            us(loop["compute_p99"]),
            "",
            f"<= {LOOP_COMPUTE_P99_S * 1e6:.0f} us",
            loop["compute_p99"] <= LOOP_COMPUTE_P99_S,
            "",
        ),
        (
            "mean rate",
            "-",
            f"{loop['rate_hz']:.3f} Hz",
            f"{rate_off * 100:+.4f} %",
            f"within {LOOP_RATE_TOLERANCE * 100:g} %",
            abs(rate_off) <= LOOP_RATE_TOLERANCE,
            f"{py['rate_hz']:.3f} Hz" if py else "",
        ),
    ]
    print()
    print(
        f"{'':26s}{'cyclictest (floor)':>{w}s}{'loop (production)':>{w}s}{'loop - floor':>{w}s}"
        f"   {'target':26s} met   {'empty tick, Python':>18s}"
    )
    ok = True
    for label, f, lo, diff, target, met, pyv in rows:
        mark = "" if met is None else ("yes" if met else "NO")
        ok = ok and met is not False
        print(f"{label:26s}{f:>{w}s}{lo:>{w}s}{diff:>{w}s}   {target:26s} {mark:4s}  {pyv:>18s}")
    print(
        f"\ncyclictest: {floor.samples} wake-ups, priority {floor.priority or 'normal'}, "
        f"{'CPU ' + str(floor.cpu) if floor.cpu >= 0 else 'any CPU'}; {floor.note}"
    )
    rt = loop.get("realtime") or {}
    if rt:
        print(
            f"loop's realtime settings (trial file /timing): {rt.get('realtime_policy')} "
            f"{rt.get('realtime_priority')}, cpu {rt.get('realtime_cpu')}, memory locked "
            f"{bool(rt.get('realtime_memory_locked'))}, refused: {rt.get('realtime_refused') or 'nothing'}"
        )
    if loop.get("emulator"):
        print(f"{loop['emulator']} (the keep-alive's included), for the loop's {loop['ticks']} ticks")
    if loop["status"] != "complete":
        print(f"note: the loop's run ended {loop['status']}: {loop['reason']}")
    print("all of issue 13's targets met" if ok else "not every target met (see the NO rows)")
    return ok


def pair_names(pairs: int) -> list[tuple[str, str]]:
    """The runs of each pair without and with the outlet: (``loop``, ``stream``), (``loop 2``, ...)."""
    return [("loop", "stream") if k == 1 else (f"loop {k}", f"stream {k}") for k in range(1, pairs + 1)]


def report_pairs(results: dict[str, dict[str, Any]], pairs: int) -> bool:
    """The issue-14 table: each pair's loop without and with the LSL outlet; True when every pair
    meets both targets."""
    w = 16
    print(
        f"\nthe LSL outlet, pair by pair (runs alternated: without, with, without, ...)\n"
        f"{'':34s}{'without':>{w}s}{'with outlet':>{w}s}{'with - without':>{w}s}   {'target':16s} met"
    )
    ok = True
    for k, (a, b) in enumerate(pair_names(pairs), 1):
        lo, st = results[a], results[b]
        per_lo, per_st = (1e4 * r["late_1ms"] / r["ticks"] for r in (lo, st))
        late_ok = abs(per_st - per_lo) <= 1.0
        comp_ok = abs(st["compute_p99"] - lo["compute_p99"]) <= 10e-6
        ok = ok and late_ok and comp_ok
        rows = [
            (
                "later than 1 ms / 10 000",
                f"{per_lo:.1f}",
                f"{per_st:.1f}",
                f"{per_st - per_lo:+.1f}",
                "within 1",
                late_ok,
            ),
            (
                "tick compute p99",
                us(lo["compute_p99"]),
                us(st["compute_p99"]),
                f"{(st['compute_p99'] - lo['compute_p99']) * 1e6:+.0f} us",
                "within 10 us",
                comp_ok,
            ),
            ("tick compute median", us(lo["compute_median"]), us(st["compute_median"]), "", "", None),
            ("lateness p99", us(lo["p99"]), us(st["p99"]), f"{(st['p99'] - lo['p99']) * 1e6:+.0f} us", "", None),
            ("lateness p99.9", us(lo["p999"]), us(st["p999"]), f"{(st['p999'] - lo['p999']) * 1e6:+.0f} us", "", None),
        ]
        pad = " " * len(f"pair {k}: ")
        for i, (label, x, y, d, target, met) in enumerate(rows):
            mark = "" if met is None else ("yes" if met else "NO")
            head = f"pair {k}: " if i == 0 else pad
            print(f"{head + label:34s}{x:>{w}s}{y:>{w}s}{d:>{w}s}   {target:16s} {mark}")
        print(f"{pad}receiver: {st.get('inlet') or '-'}")
        for name, r in ((a, lo), (b, st)):
            if r["status"] != "complete":
                print(f"note: the {column(name)} run ended {r['status']}: {r['reason']}")
    print(
        "the outlet met issue 14's targets in every pair"
        if ok
        else "the outlet did not meet issue 14's targets in every pair (see the NO rows)"
    )
    return ok


# --- the outlet switched on and off within one trial (issue 14, --ab-blocks) ----------------
# One trial, one emulator, one receiver, the same realtime settings throughout; its time cut
# into segments of three arms: B with the trial's LSL outlet open (in the writer process, as in
# production, the receiver pulling every sample), A and A' without it (closed: no outlet
# threads, nothing pushed, the receiver looking for a stream). A' is A under another name: the
# A'-A differences are the method's own noise floor (an A/A control). Each block of six
# segments is mirrored (outer, middle, inner, inner, middle, outer) so that every arm's mean
# place in the block is the same and a drift linear in time cancels in each block's
# differences; the arms' places rotate from block to block (ROTATIONS), so that over three
# blocks a quadratic drift cancels too. Figures per block, then paired differences over blocks.
ARM_OFF, ARM_OFF2, ARM_ON = "A", "A'", "B"
ROTATIONS = ((ARM_OFF, ARM_OFF2, ARM_ON), (ARM_ON, ARM_OFF, ARM_OFF2), (ARM_OFF2, ARM_ON, ARM_OFF))
TOGGLE_START_S = 2.0  #: the first segment starts here (the trial's start and first enable before)
TOGGLE_TAIL_S = 1.0  #: trial time after the last segment
RECEIVER_GAP_S = 1.0  #: the receiver takes an outlet for gone after this long without a sample
Segment = tuple[float, float, str, int]  #: (start s, end s, arm, block) in trial time


def toggle_schedule(blocks: int, segment_s: float, start_s: float = TOGGLE_START_S) -> list[Segment]:
    """Every segment of ``blocks`` mirrored blocks (see the section's comment)."""
    out: list[Segment] = []
    t = start_s
    for k in range(blocks):
        o, m, i = ROTATIONS[k % len(ROTATIONS)]
        for arm in (o, m, i, i, m, o):
            out.append((t, t + segment_s, arm, k))
            t += segment_s
    return out


@dataclasses.dataclass(frozen=True)
class ToggledSpec(StreamSpec):
    """The trial's outlets, open only during the segments of arm B (picklable: the writer process
    opens them, as it opens the production spec)."""

    schedule: tuple[Segment, ...] = ()

    def open(self) -> Any:  # type: ignore[override]
        return ToggledSink(self)


class ToggledSink:
    """A :class:`~exo_cli.trial.writer.Sink` in the writer process: the production
    :class:`~exo_cli.stream.lsl.LslSink`, opened when a drain's last row is in a B segment and
    dropped (its outlets destroyed) when it is not. A switch happens at the first drain after a
    segment's start (the flush interval, 0.1 s), and the opening and the dropping run in a thread
    of their own, so that they never hold up the drain (the production outlet opens once, before
    the trial): the guard at each segment's start skips them. At the end it prints (stderr) how
    long the openings and droppings took and the longest gap between two drains."""

    def __init__(self, spec: ToggledSpec) -> None:
        import threading

        self.base = StreamSpec(trials=spec.trials, timebase=spec.timebase)
        self.schedule = spec.schedule
        self.starts = np.array([s[0] for s in spec.schedule])
        self.sink: Any = None
        self.want_on = False
        self.busy = False  #: a switch is under way in its thread
        self.lock = threading.Lock()
        self.opened = 0
        self.open_s: list[float] = []
        self.drop_s: list[float] = []
        self.last_drain = 0.0
        self.max_gap_s = 0.0

    def arm_at(self, t: float) -> str:
        i = int(np.searchsorted(self.starts, t, side="right")) - 1
        return self.schedule[i][2] if i >= 0 and t < self.schedule[i][1] else ARM_OFF

    def _switch(self) -> None:
        """In its own thread: open or drop until the sink is as wanted."""
        while True:
            with self.lock:
                on, sink = self.want_on, self.sink
                if on == (sink is not None):
                    self.busy = False
                    return
            t0 = time.perf_counter()
            if on:
                new = LslSink(self.base)
                self.open_s.append(time.perf_counter() - t0)
                with self.lock:
                    self.sink = new
                    self.opened += 1
            else:
                with self.lock:
                    self.sink = None
                sink.drop()
                del sink
                self.drop_s.append(time.perf_counter() - t0)

    def rows(self, b: int, signals: Any, events: Any) -> None:
        import threading

        now = time.perf_counter()
        if self.last_drain:
            self.max_gap_s = max(self.max_gap_s, now - self.last_drain)
        self.last_drain = now
        t = signals.get("time")
        if t is not None and len(t):
            with self.lock:
                self.want_on = self.arm_at(float(t[-1])) == ARM_ON
                start = not self.busy and self.want_on != (self.sink is not None)
                self.busy = self.busy or start
                sink = self.sink if self.want_on else None
            if start:
                threading.Thread(target=self._switch, daemon=True).start()
            if sink is not None:
                sink.rows(b, signals, events)

    def flushed(self) -> None:
        pass

    def close(self, statuses: Any) -> None:
        with self.lock:
            sink, self.sink = self.sink, None
        if sink is not None:
            sink.drop()

        def ms(x: list[float]) -> str:
            return f"median {1e3 * np.median(x):.0f} ms, longest {1e3 * max(x):.0f} ms" if x else "-"

        print(
            f"  writer: outlet opened {self.opened} times ({ms(self.open_s)}), dropped ({ms(self.drop_s)}) "
            f"in a thread; longest gap between two drains {1e3 * self.max_gap_s:.0f} ms",
            file=sys.stderr,
            flush=True,
        )


def serve_receiver(name: str) -> int:
    """A receiver for the whole run (LabRecorder's part): whenever a stream ``name`` is there,
    every sample of it; between, it looks for one again. Ends when its stdin closes, printing how
    many samples from how many outlets, and its CPU time."""
    import threading

    from exo_cli.stream.clock import import_pylsl

    off_loop_cpu()  # before pylsl starts its threads: they inherit the affinity
    pylsl = import_pylsl()
    stop = threading.Event()

    def wait_stdin() -> None:
        sys.stdin.read()
        stop.set()

    threading.Thread(target=wait_stdin, daemon=True).start()
    n = outlets = 0
    lags: list[float] = []  #: from an outlet's creation (its info's created_at) to its first sample here
    while not stop.is_set():
        found = pylsl.resolve_byprop("name", name, timeout=1.0)
        if not found:
            continue
        inlet = pylsl.StreamInlet(found[0], max_buflen=60, recover=False)
        try:
            inlet.open_stream(timeout=5)
            outlets += 1
            last = time.monotonic()
            first = True
            # an outlet that is gone: liblsl tries to reconnect instead of raising LostError, so
            # a second without samples (an open outlet pushes every 0.1 s) means it is gone
            while not stop.is_set() and time.monotonic() - last < RECEIVER_GAP_S:
                _, ts = inlet.pull_chunk(timeout=0.0, max_samples=10_000)
                if ts:
                    if first:
                        lags.append(pylsl.local_clock() - found[0].created_at())
                        first = False
                    n += len(ts)
                    last = time.monotonic()
                else:
                    time.sleep(0.02)
        except (pylsl.util.LostError, pylsl.util.TimeoutError):
            pass
        finally:
            del inlet
    lag = f", first sample {np.median(lags):.2f} s (median) after the outlet opened" if lags else ""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    print(f"receiver: {n} samples from {outlets} outlets{lag}, {ru.ru_utime + ru.ru_stime:.1f} s CPU", flush=True)
    return 0


def proc_jiffies(pid: int) -> int:
    """utime + stime of process ``pid`` (every thread of it, clock ticks); 0 if it is gone."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return 0
    return int(f[11]) + int(f[12])


def writer_pid(parent: int) -> int:
    """The trial writer process among ``parent``'s children (multiprocessing spawn); 0 if none."""
    kids: list[int] = []
    with contextlib.suppress(OSError):
        for t in os.listdir(f"/proc/{parent}/task"):
            with contextlib.suppress(OSError):
                kids += [int(c) for c in Path(f"/proc/{parent}/task/{t}/children").read_text().split()]
    for pid in kids:
        with contextlib.suppress(OSError):
            if b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes():
                return pid
    return 0


def serve_load(watch: str) -> int:
    """Samples the machine's CPU counters (/proc/stat, every CPU) and the CPU time of the loop's
    process, the trial writer process and the receiver (``watch``: "loop pid,receiver pid") every
    0.25 s until stdin closes, then prints them as JSON: rows of (time.perf_counter s, busy
    jiffies, all jiffies, the three processes' jiffies)."""
    import threading

    off_loop_cpu()
    loop_pid, receiver_pid = (int(x) for x in watch.split(","))
    stop = threading.Event()

    def wait_stdin() -> None:
        sys.stdin.read()
        stop.set()

    threading.Thread(target=wait_stdin, daemon=True).start()
    rows = []
    writer = 0
    while not stop.wait(0.25):
        f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
        idle = f[3] + (f[4] if len(f) > 4 else 0)  # idle + iowait
        writer = writer if writer and Path(f"/proc/{writer}").exists() else writer_pid(loop_pid)
        procs = [proc_jiffies(p) if p else 0 for p in (loop_pid, writer, receiver_pid)]
        rows.append((time.perf_counter(), sum(f) - idle, sum(f), *procs))
    print(json.dumps(rows), flush=True)
    return 0


def helper(args: list[str]) -> subprocess.Popen[str]:
    """This benchmark in a child process (``--serve-receiver`` / ``--serve-load``), its stdin the
    stop signal, its stderr kept in a file (liblsl logs every outlet that goes away)."""
    err = tempfile.TemporaryFile("w+")  # noqa: SIM115 (closed in stop_helper)
    proc = subprocess.Popen(
        [sys.executable, __file__, *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, text=True
    )
    proc.stderr_file = err  # type: ignore[attr-defined]
    return proc


def stop_helper(proc: subprocess.Popen[str]) -> str:
    """Stop a helper; its output. Its stderr is printed, but for liblsl's lines about an outlet gone."""
    assert proc.stdin is not None and proc.stdout is not None
    proc.stdin.close()
    try:
        out = proc.stdout.read()
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        out = ""
    err = proc.stderr_file  # type: ignore[attr-defined]
    err.seek(0)
    for line in err.read().splitlines():
        if line.strip() and "Stream transmission broke off" not in line:
            print("  " + line, file=sys.stderr)
    err.close()
    return out.strip()


def run_toggled(emu: Emulator, ov: dict[str, Any], out: Path, schedule: list[Segment]) -> dict[str, Any]:
    """The production run with ``stream=True`` whose outlet only B's segments have; its every
    tick's lateness and compute, the receiver's and the machine's figures."""
    import exo_cli.stream.lsl as lsl
    from exo_cli.protocol import load_protocol

    proto = load_protocol(PROTOCOL, overrides=ov)
    name = f"exo-{proto.name}-{proto.subject('S1').id}"
    saved = lsl.live_setup

    def toggled_setup(**kw: Any) -> Any:
        live = saved(**kw)
        if live.spec is not None:
            s = live.spec
            live.spec = ToggledSpec(trials=s.trials, timebase=s.timebase, schedule=tuple(schedule))
        return live

    receiver = helper(["--serve-receiver", name, "--cpu", str(REALTIME["cpu"])])
    load = helper(["--serve-load", f"{os.getpid()},{receiver.pid}", "--cpu", str(REALTIME["cpu"])])
    lsl.live_setup = toggled_setup  # type: ignore[assignment]
    clock = recording_clock()
    from exo_cli.errors import ExoError

    try:
        res = run_once(emu, ov, clock, out, NoProbe(), stream=True, inlet=False)
    except ExoError as err:  # a safety stop that raises (the writer process stalled): its file has every row
        files = sorted(out.glob("*.h5"))
        if not files or not clock.started:
            raise
        res = {"path": str(files[0]), "ticks": 10**9, "status": "aborted", "reason": str(err)}
    finally:
        lsl.live_setup = saved  # type: ignore[assignment]
        got = stop_helper(receiver)
        samples = json.loads(stop_helper(load) or "[]")
    _, compute, late = read_timing(Path(res["path"]), res["ticks"])
    if res["status"] != "complete":
        t_end = late.size * 1e-3
        arm = next((a for t0, t1, a, _ in schedule if t0 <= t_end < t1), "none")
        print(f"  the trial ended {res['status']} at {t_end:.1f} s (in a segment of arm {arm}): {res['reason']}")
    return res | {
        "late_s": late,
        "compute_s": compute,
        "t0": clock.started[-1],
        "receiver": got,
        "load": np.asarray(samples, dtype=np.float64).reshape(-1, 6),
    }


def block_figures(run: dict[str, Any], schedule: list[Segment], guard_s: float, dt: float) -> list[dict[str, Any]]:
    """Per block and arm: ticks, ticks later than 1 ms, tick compute p99 (s), the machine's CPU
    busy share and the loop's, the writer's and the receiver's process's share of one CPU
    (``cpu``), over the arm's two segments less ``guard_s`` at each one's start. Blocks the
    trial did not finish are left out."""
    late, compute, load = run["late_s"], run["compute_s"], run["load"]
    n = late.size
    blocks: dict[int, dict[str, list[np.ndarray]]] = {}
    busy: dict[int, dict[str, list[np.ndarray]]] = {}
    tck = os.sysconf("SC_CLK_TCK")
    for t0, t1, arm, k in schedule:
        i0, i1 = int(np.ceil((t0 + guard_s) / dt)), int(t1 / dt)
        if i1 > n:
            blocks.pop(k, None)
            break
        blocks.setdefault(k, {}).setdefault(arm, []).append(np.arange(i0, i1))
        if len(load) > 1:  # the machine's busy jiffies over the segment, from the sampler's clock
            span = [run["t0"] + t0 + guard_s, run["t0"] + t1]
            d = np.array([np.diff(np.interp(span, load[:, 0], load[:, c]))[0] for c in range(1, 6)])
            # the machine's busy share of all CPUs; each process's share of one CPU
            shares = np.concatenate([[d[0] / max(d[1], 1.0)], d[2:] / tck / (span[1] - span[0])])
            busy.setdefault(k, {}).setdefault(arm, []).append(shares)
    out = []
    for k, arms in sorted(blocks.items()):
        if len(arms) < 3 or any(len(v) < 2 for v in arms.values()):
            continue
        row: dict[str, Any] = {"block": k}
        for arm, idx in arms.items():
            i = np.concatenate(idx)
            row[arm] = {
                "ticks": int(i.size),
                "late": int(np.count_nonzero(late[i] > 1e-3)),
                "episodes": late_episodes_1ms(late[i]),
                "p99": float(np.percentile(compute[i], 99)),
                "cpu": np.mean(busy[k][arm], axis=0) if k in busy and arm in busy[k] else np.full(4, np.nan),
            }
        out.append(row)
    return out


def median_ci(d: np.ndarray) -> tuple[float, float, float]:
    """The median of paired differences and its 95 % interval (bootstrap over the pairs)."""
    from scipy.stats import bootstrap

    if d.size < 3 or np.all(d == d[0]):
        return float(np.median(d)), float(np.min(d)), float(np.max(d))
    ci = bootstrap(
        (d,),
        np.median,
        confidence_level=0.95,
        n_resamples=9999,
        method="percentile",
        random_state=np.random.default_rng(14),
    ).confidence_interval
    return float(np.median(d)), float(ci.low), float(ci.high)


def pooled_rate_diff_ci(rows: list[dict[str, Any]], arm: str) -> tuple[float, float, float]:
    """Late ticks per 10 000 of ``arm`` minus A's, pooled over every block, with a 95 % interval
    from a bootstrap over blocks (late ticks come in runs after a stall: blocks, not ticks, are
    the independent units)."""
    from scipy.stats import bootstrap

    x = np.array([[r[arm]["late"], r[arm]["ticks"], r[ARM_OFF]["late"], r[ARM_OFF]["ticks"]] for r in rows], float)

    def stat(lb: np.ndarray, tb: np.ndarray, la: np.ndarray, ta: np.ndarray, axis: int = -1) -> np.ndarray:
        return 1e4 * (np.sum(lb, axis=axis) / np.sum(tb, axis=axis) - np.sum(la, axis=axis) / np.sum(ta, axis=axis))

    est = float(stat(*x.T))
    if len(rows) < 3 or not x[:, [0, 2]].any():
        return est, est, est
    ci = bootstrap(
        tuple(x.T),
        stat,
        paired=True,
        vectorized=True,
        n_resamples=9999,
        method="percentile",
        random_state=np.random.default_rng(14),
    ).confidence_interval
    return est, float(ci.low), float(ci.high)


def poisson_ci(k: int) -> tuple[float, float]:
    """Exact (Garwood) 95 % interval of a Poisson count ``k``."""
    from scipy.stats import chi2

    lo = 0.0 if k == 0 else float(chi2.ppf(0.025, 2 * k) / 2)
    return lo, float(chi2.ppf(0.975, 2 * k + 2) / 2)


def verdict(lo: float, hi: float, tol: float) -> str:
    """What an interval says against a target |difference| <= tol."""
    if -tol <= lo and hi <= tol:
        return "shown within"
    if lo > tol:
        return "OUTSIDE (worse)"
    if hi < -tol:
        return "OUTSIDE (better)"
    return "not resolved"


AA_HEAD = "A' - A (noise floor)"
AA_SPREAD = "A' - A 2.5-97.5 %"


def report_toggled(run: dict[str, Any], rows: list[dict[str, Any]], args: argparse.Namespace) -> None:
    """The issue-14 figures of the within-trial design."""
    print(
        f"\nthe LSL outlet switched on and off within one trial: {len(rows)} blocks of 6 segments of "
        f"{args.segment_s:g} s (the first {args.guard_s:g} s of each left out), arms A and A' without the "
        f"outlet, B with it; trial {run['status']}{': ' + run['reason'] if run['reason'] else ''}"
    )
    print(f"  {run['receiver'] or 'receiver: no output'}; {run['emulator']}")
    print("\nper arm, pooled over the blocks:")
    print(
        f"  {'arm':4s}{'ticks':>10s}{'late > 1 ms':>13s}{'per 10 000 (95 % Poisson)':>30s}{'runs':>7s}"
        f"{'compute p99 (median of blocks)':>33s}{'machine busy':>14s}   CPU of: loop process, writer, receiver"
    )
    for arm in (ARM_OFF, ARM_OFF2, ARM_ON):
        ticks = sum(r[arm]["ticks"] for r in rows)
        k = sum(r[arm]["late"] for r in rows)
        ep = sum(r[arm]["episodes"] for r in rows)
        lo, hi = poisson_ci(k)
        p99 = np.median([r[arm]["p99"] for r in rows])
        cpu = 100 * np.nanmean([r[arm]["cpu"] for r in rows], axis=0)
        rate = f"{1e4 * k / ticks:.2f} ({1e4 * lo / ticks:.2f}-{1e4 * hi / ticks:.2f})"
        procs = " / ".join(f"{c:.1f} %" for c in cpu[1:])
        print(f"  {arm:4s}{ticks:>10d}{k:>13d}{rate:>30s}{ep:>7d}{us(p99):>33s}{cpu[0]:>13.0f}%   {procs}")
    print(
        f"\npaired differences over blocks (median, 95 % bootstrap interval over the {len(rows)} blocks):"
        f"\n  {'':34s}{'B - A (the outlet)':>30s}{AA_HEAD:>30s}{AA_SPREAD:>26s}   target        B - A"
    )
    for label, key, scale, unit, tol in (
        ("late ticks per 10 000", "late", 1.0, "", 1.0),
        ("tick compute p99", "p99", 1e6, " us", 10.0),
        ("CPU of the loop's process", 1, 100.0, " %", None),
        ("CPU of the writer process", 2, 100.0, " %", None),
        ("CPU of the receiver", 3, 100.0, " %", None),
    ):
        cells = []
        for arm in (ARM_ON, ARM_OFF2):
            if key == "late":
                d = np.array(
                    [1e4 * (r[arm]["late"] / r[arm]["ticks"] - r[ARM_OFF]["late"] / r[ARM_OFF]["ticks"]) for r in rows]
                )
            elif isinstance(key, int):  # a share of one CPU (the sampler's)
                d = np.array([scale * (r[arm]["cpu"][key] - r[ARM_OFF]["cpu"][key]) for r in rows])
                if np.isnan(d).any():
                    break
            else:
                d = np.array([scale * (r[arm][key] - r[ARM_OFF][key]) for r in rows])
            m, lo, hi = median_ci(d)
            cells.append((m, lo, hi, d))
        if len(cells) < 2:
            continue
        (mb, lob, hib, _), (ma, loa, hia, da) = cells
        spread = f"{np.percentile(da, 2.5):+.1f} .. {np.percentile(da, 97.5):+.1f}{unit}"
        print(
            f"  {label:34s}{f'{mb:+.2f} [{lob:+.2f}, {hib:+.2f}]{unit}':>30s}"
            f"{f'{ma:+.2f} [{loa:+.2f}, {hia:+.2f}]{unit}':>30s}{spread:>26s}"
            + (f"   within {tol:g}{unit:4s} {verdict(lob, hib, tol)}" if tol is not None else "")
        )
    for arm, label in ((ARM_ON, "B - A"), (ARM_OFF2, "A' - A")):
        est, lo, hi = pooled_rate_diff_ci(rows, arm)
        print(
            f"  {'late per 10 000, pooled, ' + label:34s}{f'{est:+.2f} [{lo:+.2f}, {hi:+.2f}]':>30s}"
            f"{'':56s}   within 1     {verdict(lo, hi, 1.0) if arm == ARM_ON else ''}"
        )
    ka, kb = (sum(r[a]["late"] for r in rows) for a in (ARM_OFF, ARM_ON))
    ta, tb = (sum(r[a]["ticks"] for r in rows) for a in (ARM_OFF, ARM_ON))
    half = 1.96e4 * np.sqrt(ka / ta**2 + kb / tb**2)
    print(
        f"\nthe counts alone (Poisson, independent ticks) resolve B - A to +-{half:.2f} per 10 000 at these rates "
        f"and tick counts; late ticks come in runs after a stall, so the bootstrap over blocks is wider."
        "\n'shown within': the interval lies inside the target; 'OUTSIDE (worse/better)': it lies beyond it, the"
        " outlet's arm having more/fewer; 'not resolved': it straddles the target's edge (the A' - A column is"
        " the same figure between two arms without the outlet: how fine the method resolves on this machine)."
    )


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
    args = " ".join(f"'{a}'" for a in [sys.executable, __file__, *sys.argv[1:], "--netns", "no"])
    return subprocess.call(["unshare", "--net", "sh", "-c", f"{setup} && exec {args}"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--emulator", choices=("process", "thread"), default="process")
    ap.add_argument(
        "--quick", action="store_true", help="the production loop and the floors only (and the --pairs, if given)"
    )
    ap.add_argument(
        "--pairs",
        type=int,
        default=None,
        help="runs of the loop without and with the LSL outlet, alternated (default 1, with --quick 0)",
    )
    ap.add_argument(
        "--probe",
        action="store_true",
        help="run the stall probe (it wakes each CPU 2000 times a second) and split late ticks by it",
    )
    ap.add_argument(
        "--priority", type=int, default=80, help="SCHED_FIFO priority of the loop and cyclictest (0: normal)"
    )
    ap.add_argument("--cpu", type=int, default=-1, help="the CPU of the loop and cyclictest (-1: any)")
    ap.add_argument("--no-lock", action="store_true", help="do not lock memory")
    ap.add_argument(
        "--netns",
        choices=("auto", "no"),
        default="auto",
        help="auto: as root, run in a loopback-only network namespace (udp_multicast off the NIC)",
    )
    ap.add_argument(
        "--ab-blocks",
        type=int,
        default=0,
        help="issue 14 within one trial: this many mirrored blocks of six segments, the LSL outlet open in "
        "a third of them (B), closed in the rest (A, A': the A/A control); only this run",
    )
    ap.add_argument("--segment-s", type=float, default=6.0, help="length of each --ab-blocks segment (s)")
    ap.add_argument(
        "--guard-s",
        type=float,
        default=1.0,
        help="left out at the start of each segment (the switch, and the receiver finding a new outlet: 0.6 s)",
    )
    ap.add_argument("--serve-emulator", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--channel", default="", help=argparse.SUPPRESS)
    ap.add_argument(
        "--can",
        choices=("udp_multicast", "exo_unix"),
        default="udp_multicast",
        help="python-can interface to the emulator process (exo_unix: exo_cli/rig/unixcan.py)",
    )
    ap.add_argument("--overrides", default="{}", help=argparse.SUPPRESS)
    ap.add_argument("--serve-inlet", default="", help=argparse.SUPPRESS)
    ap.add_argument("--serve-receiver", default="", help=argparse.SUPPRESS)
    ap.add_argument("--serve-load", default="", help=argparse.SUPPRESS)
    args = ap.parse_args()
    os.environ.setdefault("LSLAPICFG", str(ROOT / "tests" / "stream" / "lsl_api_local.cfg"))
    if args.serve_emulator:
        return serve_emulator(args)
    if args.serve_inlet:
        REALTIME.update(cpu=args.cpu)
        return serve_inlet(args.serve_inlet)
    if args.serve_receiver:
        REALTIME.update(cpu=args.cpu)
        return serve_receiver(args.serve_receiver)
    if args.serve_load:
        REALTIME.update(cpu=args.cpu)
        return serve_load(args.serve_load)
    pairs = args.pairs if args.pairs is not None else (0 if args.quick else 1)
    if pairs < 0:
        ap.error("--pairs must be 0 or more")
    if args.netns == "auto" and args.emulator == "process" and not in_netns():
        rc = reexec_in_netns()
        if rc is not None:
            return rc
        print("note: not root (or no unshare/ip): udp_multicast runs over the machine's network route")
    REALTIME.update(priority=args.priority, cpu=args.cpu, lock=not args.no_lock)
    CAN_LINK.update(interface=args.can)

    if args.ab_blocks > 0:
        return main_toggled(args)
    from exo_cli.rig.machine import cyclictest_path, probe_floor, run_cyclictest
    from exo_cli.rig.stall_probe import StallProbe

    ov = overrides(args.seconds)
    load = os.getloadavg()
    print(
        f"bench_rig_loop: {args.seconds:g} s per run, emulator in a {args.emulator}"
        f"{' over ' + args.can if args.emulator == 'process' else ''}"
        f"{' (loopback-only network namespace)' if in_netns() else ''}, {os.cpu_count()} CPUs, "
        f"load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}, Python {sys.version.split()[0]}"
    )
    print(
        f"- floor: {'cyclictest' if cyclictest_path() else 'stall probe (no cyclictest)'} for {args.seconds:g} s ...",
        flush=True,
    )
    try:
        floor = run_cyclictest(args.seconds, args.priority, args.cpu, not args.no_lock)
    except RuntimeError as err:
        print(f"  {err}: the stall probe instead")
        floor = probe_floor(args.seconds, cpu=args.cpu, priority=args.priority)
    runs = [("loop", recording_clock(), "auto")]
    for a, b in pair_names(pairs):  # alternated, so that each pair meets about the same machine
        runs += [] if a == "loop" else [(a, recording_clock(), "auto")]
        runs += [(b, recording_clock(), "auto")]
    if not args.quick:
        runs += [("thread", recording_clock(), "thread"), ("naive", NaiveSleepClock, "auto")]
    results: dict[str, dict[str, Any]] = {}
    probe_cm: Any = StallProbe(threshold_s=0.001) if args.probe else NoProbe()
    with tempfile.TemporaryDirectory() as tmp, probe_cm as probe:
        for name, clock, writer in runs:
            emu = Emulator(args.emulator, ov)
            try:
                print(f"- {column(name)} ...", flush=True)
                results[name] = run_once(
                    emu,
                    ov,
                    clock,
                    Path(tmp) / name.replace(" ", "_"),
                    probe,
                    writer=writer,
                    stream=name.startswith("stream"),
                )
            finally:
                emu.close()
            results[name]["emulator"] = emu.summary
        print(f"- {COLUMNS['floor']} ...", flush=True)
        results["floor"] = run_floor(args.seconds, probe)
    if not args.quick:
        report(results)
    report_against_floor(results["loop"], floor, results.get("floor"))
    if pairs:
        report_pairs(results, pairs)
    return 0


def main_toggled(args: argparse.Namespace) -> int:
    """``--ab-blocks``: the within-trial measurement of the LSL outlet alone."""
    if args.segment_s <= 2 * args.guard_s or args.guard_s < 0.2:
        raise SystemExit("--segment-s must be more than twice --guard-s, and --guard-s at least 0.2 (a switch)")
    schedule = toggle_schedule(args.ab_blocks, args.segment_s)
    seconds = schedule[-1][1] + TOGGLE_TAIL_S
    ov = overrides(seconds)
    load = os.getloadavg()
    print(
        f"bench_rig_loop --ab-blocks: one trial of {seconds:.0f} s "
        f"({args.ab_blocks} blocks x 6 x {args.segment_s:g} s), "
        f"emulator in a {args.emulator}{' (loopback-only network namespace)' if in_netns() else ''}, "
        f"{os.cpu_count()} CPUs, load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}, "
        f"priority {REALTIME['priority']}, cpu {REALTIME['cpu']}, LSLAPICFG {os.environ.get('LSLAPICFG')}",
        flush=True,
    )
    with tempfile.TemporaryDirectory() as tmp:
        emu = Emulator(args.emulator, ov)
        try:
            run = run_toggled(emu, ov, Path(tmp) / "ab", schedule)
        finally:
            emu.close()
        run["emulator"] = emu.summary
    load = os.getloadavg()
    rows = block_figures(run, schedule, args.guard_s, 1e-3)
    if len(rows) < 3:
        print(f"only {len(rows)} whole blocks (the trial ended {run['status']}: {run['reason']}): no figures")
        return 1
    report_toggled(run, rows, args)
    print(f"load average at the end: {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
