"""Benchmark: the rig's 1 kHz control loop against the rig emulator (issue 5 targets).

The real path: ``run_session`` with a :class:`~exo_cli.rig.plant.RigPlant` (CAN over python-can,
the IMU over a pseudo-terminal), so the loop is ``ControlLoop`` with its ``RealTimeClock``
(absolute deadlines, sleep then a 0.3 ms spin, the garbage collector frozen, the file written
by the writer thread). For every tick its lateness against its deadline t0 + k dt (the loop's
own /timing record). Then, in the same run, three baselines:

- the same session with the trial's LSL outlet (``stream=True``: the outlet lives in the writer
  process and pushes each drain's rows there), with a receiver in another process pulling
  every sample (``--serve-inlet``): the loop must not notice;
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
python-can ``virtual``, sharing the interpreter lock). A stall probe (one sleeping process per
CPU, ``exo_cli.rig.stall_probe``) measures how long the machine itself stood still meanwhile,
and late ticks are split into those a machine stall explains and the rest.

So that a 60 s run measures timing instead of ending at the first machine freeze (a safety
stop is the right answer to one, and the fault tests show it), the host's drive and IMU
timeouts are 1 s here and the counter_echo lag check is out of reach (255: after a long freeze
the loop runs its missed ticks back to back, and an emulator in this process answers them late),
set in code because the rig file and the protocol refuse such values; the emulator's watchdog
is 1 s, and the drive-not-following check needs 5 s of error (a freeze longer than its 0.1 s
stopped a run).  Everything else is the production path. Not a test; prints figures.

Usage: ``python benchmarks/bench_rig_loop.py [--seconds 60] [--emulator process|thread] [--quick]``
(``--quick``: the production loop, with and without the LSL outlet, and the floor only). LSL is
kept to this machine (``LSLAPICFG``: tests/stream/lsl_api_local.cfg unless set).
"""

from __future__ import annotations

import argparse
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

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"
GROUP = "239.74.163.{}"
CLEAR_S = 0.05  #: a tick this long after the end of a machine stall counts as clear of it
BENCH_SAFETY = {
    "safety.drive_timeout_s": 1.0, "safety.imu_timeout_s": 1.0,
    "safety.max_angle_step_rad": 3.0, "safety.max_force_rate_n_s": 1e7,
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
    bus = can.Bus(interface="udp_multicast", channel=args.channel)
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


class Emulator:
    """The emulator in a child process (udp_multicast) or in this one (virtual)."""

    def __init__(self, mode: str, ov: dict[str, Any]) -> None:
        self.mode = mode
        self.proc: subprocess.Popen[str] | None = None
        self.emu: Any = None
        if mode == "process":
            self.interface, self.channel = "udp_multicast", GROUP.format(100 + os.getpid() % 100)
            self.proc = subprocess.Popen(
                [sys.executable, __file__, "--serve-emulator", "--channel", self.channel,
                 "--overrides", json.dumps(ov)],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
            )
            assert self.proc.stdout is not None
            line = self.proc.stdout.readline()
            if not line.startswith("IMU "):
                raise SystemExit(f"the emulator process did not start: {line!r}")
            self.imu_port = line.split(" ", 1)[1].strip()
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

    def close(self) -> None:
        if self.proc is not None:
            assert self.proc.stdin is not None and self.proc.stdout is not None
            self.proc.stdin.close()
            print("  " + self.proc.stdout.read().strip())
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

    def __init__(self, rate_hz: float, spin_s: float = 0.0) -> None:
        self.dt = 1.0 / rate_hz
        self.t0 = 0.0

    def start(self) -> None:
        self.t0 = time.perf_counter()
        NaiveSleepClock.started.append(self.t0)

    def now_s(self) -> float:
        return time.perf_counter() - self.t0

    def wait(self, k: int) -> float:
        if k:
            time.sleep(self.dt)
        return max(0.0, time.perf_counter() - (self.t0 + k * self.dt))


# --- one run ---------------------------------------------------------------------------------
def serve_inlet(name: str) -> int:
    """A receiver in its own process: every sample of ``name`` until the stream ends."""
    from exo_cli.stream.clock import import_pylsl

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


def run_once(
    emu: Emulator, ov: dict[str, Any], clock_cls: Any, out: Path, probe: Any, writer: str = "auto",
    stream: bool = False,
) -> dict[str, Any]:
    import exo_cli.run.session as session
    from exo_cli.protocol import load_protocol
    from exo_cli.rig.config import CanConfig, ImuConfig, LimitsConfig, RigConfig, RigFile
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
    )
    rig = RigFile(path=out / "bench-rig.toml", text="(built in bench_rig_loop.py)", config=cfg)
    plant = RigPlant(rig, proto.body.safety, proto.body.timing, cue=None)
    plant.open()
    saved = session.RealTimeClock  # type: ignore[attr-defined]
    session.RealTimeClock = clock_cls  # type: ignore[attr-defined]
    receiver = None
    if stream:
        receiver = subprocess.Popen(
            [sys.executable, __file__, "--serve-inlet", f"exo-{proto.name}-{subj.id}"],
            stdout=subprocess.PIPE, text=True,
        )
    # no --stream-wait: the loop starts as promptly as without the outlet (a delay between opening
    # the rig and the first enable changes what the emulator does); the receiver joins a moment
    # after the start and misses the first samples
    opts = SessionOptions(out=out, force=True, writer=writer, stream=stream)
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    res = None
    try:
        res = run_session(proto, [subj], opts, plant=plant)
    finally:
        session.RealTimeClock = saved  # type: ignore[attr-defined]
        plant.close()
        if receiver is not None:
            assert receiver.stdout is not None
            receiver.wait(timeout=30)
            rows = res.outcomes[0].rows if res else "?"
            print("  " + receiver.stdout.read().strip() + f" (of {rows} rows in the file)")
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    assert res is not None
    o = res.outcomes[0]
    n = int(o.rows)
    from exo_cli.trial.reader import load_trial

    tim = load_trial(o.path).timing or {}  # the buffer is a ring: the whole run is in the file
    period, compute, late = tim["period"][:n], tim["compute"][:n], tim["lateness"][:n]
    t0 = clock_cls.started[-1]
    dt = 1.0 / proto.body.timing.rate_hz
    deadlines = t0 + np.arange(n) * dt
    return summarise(late, period, compute, deadlines, t0, dt, probe) | {
        "status": o.status, "reason": o.reason,
        "cpu_s": (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime),
    }


def run_floor(seconds: float, probe: Any) -> dict[str, Any]:
    """The machine's floor: the production clock pacing an empty tick, nothing else running."""
    import gc

    from exo_cli.run.clock import RealTimeClock

    n = int(seconds * 1000)
    clock = RealTimeClock(1000.0)
    late = np.zeros(n)
    start = np.zeros(n)
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    gc.collect()
    gc.disable()
    try:
        clock.start()
        for k in range(n):
            late[k] = clock.wait(k)
            start[k] = clock.now_s()
    finally:
        gc.enable()
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    period = np.diff(start, prepend=start[0] - 1e-3)
    t0 = clock.t0_ns * 1e-9
    deadlines = t0 + np.arange(n) * 1e-3
    out = summarise(late, period, np.zeros(n), deadlines, t0, 1e-3, probe)
    cpu_s = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    return out | {"status": "complete", "reason": "", "cpu_s": cpu_s}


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
        "clear_ticks": int(clear.sum()), "clear_median": float(np.median(lc)),
        "clear_p99": float(np.percentile(lc, 99)), "clear_p999": float(np.percentile(lc, 99.9)),
        "clear_late_1ms": int(np.count_nonzero(lc > 1e-3)), "ticks": n,
        "median": float(np.median(late)), "p99": float(np.percentile(late, 99)),
        "p999": float(np.percentile(late, 99.9)), "max": float(late.max()),
        "late_1ms": int(np.count_nonzero(late > 1e-3)), "late_1ms_explained": explained,
        "rate_hz": (n - 1) / float(np.sum(period[1:])),
        "compute_median": float(np.median(compute)), "compute_p99": float(np.percentile(compute, 99)),
        "wall_s": float(wall),
        "frozen_s": probe.frozen_s(t0, t0 + wall), "stalls_5ms": sum(
            1 for a, b in probe.overlapping(t0, t0 + wall) if b - a > 0.005
        ),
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
    "loop": "loop (production)", "stream": "with the LSL outlet", "thread": "writer in a thread",
    "naive": "naive sleep(dt)",
    "floor": "empty tick (floor)",
}


def column(name: str) -> str:
    """The heading of run ``name`` (``loop 2``: the second loop of ``--pairs``)."""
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
        ("median", "lateness median", ""), ("p99", "lateness p99", "<= 200 us"),
        ("p999", "lateness p99.9", "<= 500 us"), ("max", "lateness max", ""),
    ):
        row(label, [fmt_us(results[n][key]) for n in names], target)
        if key in ("p99", "p999"):
            ratio(key)
    per = {n: r["late_1ms"] / r["ticks"] * 1e4 for n, r in results.items()}
    row("later than 1 ms per 10 000", [f"{per[n]:.1f}" for n in names], "<= 1")
    row("  of which a machine stall", [f"{r['late_1ms_explained'] / r['ticks'] * 1e4:.1f}" for r in results.values()])
    row("mean rate (Hz)", [f"{r['rate_hz']:.3f}" for r in results.values()])
    row("  off 1 kHz (%)", [f"{100.0 * (r['rate_hz'] - 1000.0) / 1000.0:+.4f}" for r in results.values()],
        "within 0.05 %")
    row("tick compute median / p99",
        [f"{r['compute_median'] * 1e6:.0f} / {r['compute_p99'] * 1e6:.0f} us" for r in results.values()])
    row("CPU of this process", [f"{100 * r['cpu_s'] / r['wall_s']:.0f} %" for r in results.values()])
    row("machine frozen (all CPUs)", [f"{r['frozen_s'] * 1e3:.0f} ms" for r in results.values()])
    row("machine stalls > 5 ms", [str(r["stalls_5ms"]) for r in results.values()])
    print(f"\nticks clear of machine stalls (none over 2 ms from {CLEAR_S * 1e3:.0f} ms before the deadline on):")
    row("  clear ticks", [f"{r['clear_ticks']} of {r['ticks']}" for r in results.values()])
    for key, label, target in (("clear_median", "  lateness median", ""), ("clear_p99", "  lateness p99", "<= 200 us"),
                               ("clear_p999", "  lateness p99.9", "<= 500 us")):
        row(label, [fmt_us(results[n][key]) for n in names], target)
    row("  later than 1 ms per 10 000",
        [f"{r['clear_late_1ms'] / max(r['clear_ticks'], 1) * 1e4:.1f}" for r in results.values()], "<= 1")
    for n, r in results.items():
        if r["status"] != "complete":
            print(f"note: the {column(n)} run ended {r['status']}: {r['reason']}")
    for n in names:
        if n.startswith("stream"):
            base = "loop" + n[len("stream"):]
            st, lp = results[n], results[base]
            d_late = per[n] - per[base]
            d_p99 = (st["compute_p99"] - lp["compute_p99"]) * 1e6
            print(f"\n{column(n)} against {column(base)}: later than 1 ms per 10 000 {d_late:+.1f} "
                  f"(target within 1), tick compute p99 {d_p99:+.1f} us (target within 10 us)")
    floor = results.get("floor")
    if floor is not None and (floor["p99"] > 200e-6 or floor["late_1ms"] / floor["ticks"] * 1e4 > 1):
        print("note: an empty tick already misses the targets on this machine: it cannot host them.")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--emulator", choices=("process", "thread"), default="process")
    ap.add_argument("--quick", action="store_true", help="the production loop and the floor only")
    ap.add_argument("--pairs", type=int, default=1, help="runs of the loop without and with the LSL outlet, alternated")
    ap.add_argument("--no-probe", action="store_true", help="no stall probe (it wakes each CPU 2000 times a second)")
    ap.add_argument("--serve-emulator", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--channel", default="", help=argparse.SUPPRESS)
    ap.add_argument("--overrides", default="{}", help=argparse.SUPPRESS)
    ap.add_argument("--serve-inlet", default="", help=argparse.SUPPRESS)
    args = ap.parse_args()
    os.environ.setdefault("LSLAPICFG", str(ROOT / "tests" / "stream" / "lsl_api_local.cfg"))
    if args.serve_emulator:
        return serve_emulator(args)
    if args.serve_inlet:
        return serve_inlet(args.serve_inlet)

    from exo_cli.rig.stall_probe import StallProbe

    ov = overrides(args.seconds)
    print(f"bench_rig_loop: {args.seconds:g} s per run, emulator in a {args.emulator}, "
          f"{os.cpu_count()} CPUs, Python {sys.version.split()[0]}")
    runs = [("loop", recording_clock(), "auto"), ("stream", recording_clock(), "auto")]
    for k in range(2, args.pairs + 1):  # alternate, so that each pair meets about the same machine
        runs += [(f"loop {k}", recording_clock(), "auto"), (f"stream {k}", recording_clock(), "auto")]
    if not args.quick:
        runs += [("thread", recording_clock(), "thread"), ("naive", NaiveSleepClock, "auto")]
    results: dict[str, dict[str, Any]] = {}
    probe_cm: Any = NoProbe() if args.no_probe else StallProbe(threshold_s=0.001)
    with tempfile.TemporaryDirectory() as tmp, probe_cm as probe:
        for name, clock, writer in runs:
            emu = Emulator(args.emulator, ov)
            try:
                print(f"- {column(name)} ...", flush=True)
                results[name] = run_once(
                    emu, ov, clock, Path(tmp) / name.replace(" ", "_"), probe, writer=writer,
                    stream=name.startswith("stream"),
                )
            finally:
                emu.close()
        print(f"- {COLUMNS['floor']} ...", flush=True)
        results["floor"] = run_floor(args.seconds, probe)
    report(results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
