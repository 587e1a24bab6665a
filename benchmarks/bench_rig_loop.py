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
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

from _rigloop.clocks import NaiveSleepClock, recording_clock

# profile_tick.py uses the benchmark's emulator and set-up through this module (import bench_rig_loop)
from _rigloop.common import (  # noqa: F401
    CAN_LINK,
    NETNS_SETUP,
    PROTOCOL,
    REALTIME,
    ROOT,
    in_netns,
    overrides,
    reexec_in_netns,
)
from _rigloop.emulator import Emulator, serve_emulator
from _rigloop.helpers import serve_inlet, serve_load, serve_receiver
from _rigloop.measure import (
    NoProbe,
    read_timing,  # noqa: F401
    run_floor,
    run_once,
)
from _rigloop.report import COLUMNS, column, pair_names, report, report_against_floor, report_pairs
from _rigloop.toggled import (
    TOGGLE_TAIL_S,
    block_figures,
    report_toggled,
    run_toggled,
    toggle_schedule,
)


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
