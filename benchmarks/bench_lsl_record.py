"""Benchmark: recording an external LSL stream with a rig trial (issue 27), against the rig
emulator, while a separate process publishes an 8-channel EMG stream at 2000 Hz on a clock
offset by a known amount (``--offset-s``: a Linux time namespace, ``unshare --time``, so that
``time_correction()`` measures it as it would a second computer's; 0 where that is refused).

1. ``--check-s`` seconds of one trial recorded the production way (the rig file's
   ``[[streams]]``, resolved before the rig opens, recorded in the writer process): samples in
   the trial's time span against nominal rate x duration (target within 0.1 %), every
   sample's trial time against the truth (the publisher stamps sample k at ``t_start + k /
   rate`` on its own clock and writes k in channel 0; target within 1 ms).
2. ``--ab-blocks N``: the loop's cost, within one trial, in mirrored blocks of six segments
   (``A A' B B A' A``, benchmarks/_rigloop/toggled.py's schedule and figures): in B the writer
   process's inlet is open and its samples are written into the file, in A and A' the inlet is
   closed (A' is A under another name: the A/A control that shows the method's noise floor).
   Per block the tick compute p99 of each arm, then the median of the per-block differences B - A
   and A' - A with 95 % bootstrap intervals (target: |B - A| within 10 us, as the outlet's).
3. ``--drains N``: what the stream's rows add to one drain of the writer process (append +
   flush of a rig file), drains with and without them alternated in one file, in this process.

Like bench_rig_loop.py it runs itself in a loopback-only network namespace as root (the
emulator's udp_multicast; ``--netns no`` to stay), and LSL is kept to this machine
(tests/stream/lsl_api_local.cfg unless LSLAPICFG is set). Not a test; prints figures.

Usage: ``python benchmarks/bench_lsl_record.py [--check-s 30] [--ab-blocks 6] [--segment-s 6]
[--guard-s 1] [--drains 600] [--offset-s 1234] [--emulator process|thread] [--netns auto|no]``
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
os.environ.setdefault("LSLAPICFG", str(ROOT / "tests" / "stream" / "lsl_api_local.cfg"))

from _rigloop.clocks import recording_clock  # noqa: E402
from _rigloop.common import NETNS_SETUP, overrides  # noqa: E402
from _rigloop.emulator import Emulator  # noqa: E402
from _rigloop.measure import NoProbe, read_timing, run_once  # noqa: E402
from _rigloop.toggled import ARM_OFF, ARM_OFF2, ARM_ON, block_figures, median_ci, toggle_schedule, verdict  # noqa: E402

from exo_cli.errors import ExoError  # noqa: E402
from exo_cli.stream import record  # noqa: E402
from exo_cli.stream.record import RecordSetup, StreamRecorder  # noqa: E402

PUBLISHER = ROOT / "tests" / "stream" / "record_outlet.py"
RATE = 2000.0
MONTAGE = "LT_L1_L,LT_L1_R,IL_L3_L,IL_L3_R"


@contextmanager
def publisher(name: str, offset_s: int) -> Iterator[tuple[float, int]]:
    """The EMG publisher in its own process (and time namespace); (t_start on its clock, offset)."""
    cmd = [sys.executable, str(PUBLISHER), name, "--channels", "8", "--rate", str(RATE), "--labels", MONTAGE]
    cmd += ["--seconds", "3600"]
    if offset_s and shutil.which("unshare"):
        probe = subprocess.run(["unshare", "--time", "--monotonic", str(offset_s), "true"], capture_output=True)
        if probe.returncode == 0:
            cmd = ["unshare", "--time", "--monotonic", str(offset_s), *cmd]
        else:
            offset_s = 0
    else:
        offset_s = 0
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        if not line.startswith("start "):
            raise SystemExit(f"the publisher did not start ({line!r})")
        yield float(line.split()[1]), offset_s
    finally:
        proc.kill()
        proc.wait(10)


@dataclasses.dataclass(frozen=True)
class ToggledSetup(RecordSetup):
    """The recorder of the production path whose inlets are open only in arm B's segments
    (picklable: the writer process opens it)."""

    schedule: tuple[tuple[float, float, str, int], ...] = ()

    def open(self, emit: Any) -> StreamRecorder:
        return ToggledRecorder(self.specs, self.timebase, emit, self.schedule)


class ToggledRecorder(StreamRecorder):
    """:class:`~exo_cli.stream.record.StreamRecorder`, its inlets opened when a drain falls in a B
    segment and closed when not, in a thread of their own (the guard at each segment's start skips
    the switch)."""

    def __init__(self, specs: Any, timebase: Any, emit: Any, schedule: Any) -> None:
        super().__init__(specs, timebase, emit)
        self.schedule = schedule
        self.starts = np.array([s[0] for s in schedule])
        self.busy = False
        self.switches = 0
        self.last_collect = 0.0
        self.max_gap = (0.0, "")
        self.max_collect = 0.0
        for st in self.streams:
            if st.inlet is not None:
                st.inlet.close_stream()
                st.inlet = None

    def _arm(self) -> str:
        if not self.timebase.started:
            return ARM_OFF
        t = self._pylsl.local_clock() - self.timebase.lsl_at_start()
        i = int(np.searchsorted(self.starts, t, side="right")) - 1
        return str(self.schedule[i][2]) if i >= 0 and t < self.schedule[i][1] else ARM_OFF

    def _switch(self, on: bool) -> None:
        for st in self.streams:
            if on and st.inlet is None:
                found = self._pylsl.resolve_bypred(st.spec.predicate, minimum=1, timeout=5.0)
                inlet = self._pylsl.StreamInlet(found[0], max_buflen=60, recover=False, as_numpy=True)
                inlet.open_stream(timeout=5.0)
                st.last_sample_wall = time.monotonic()
                st.inlet = inlet
            elif not on and st.inlet is not None:
                inlet, st.inlet = st.inlet, None
                inlet.close_stream()
        self.switches += 1
        self.busy = False

    def collect(self) -> None:
        now = time.monotonic()
        if self.last_collect:
            gap = now - self.last_collect
            if gap > self.max_gap[0]:
                self.max_gap = (gap, self._arm())
        self.last_collect = now
        self._collect()
        self.max_collect = max(self.max_collect, time.monotonic() - now)

    def close(self) -> None:
        super().close()
        print(
            f"  writer: {self.switches} switches; longest gap between two drains {1e3 * self.max_gap[0]:.0f} ms "
            f"(ending in arm {self.max_gap[1]}), longest collect {1e3 * self.max_collect:.1f} ms",
            file=sys.stderr,
            flush=True,
        )

    def _collect(self) -> None:
        want = self._arm() == ARM_ON
        if not self.busy and any((st.inlet is not None) != want for st in self.streams):
            self.busy = True
            threading.Thread(target=self._switch, args=(want,), daemon=True).start()
        if self.busy:
            return
        live = [st for st in self.streams if st.inlet is not None]
        saved, self.streams = self.streams, live
        try:
            super().collect()
        finally:
            self.streams = saved


@contextmanager
def recording(specs: list[Any], setup_cls: Any = None, **setup_kw: Any) -> Iterator[None]:
    """The benchmark's rig plant (built in code by run_once) records ``specs``, through
    ``setup_cls`` (the production RecordSetup, or the toggled one)."""
    from exo_cli.rig.plant import RigPlant

    saved_open, saved_setup = RigPlant.open, record.RecordSetup

    def open_(self: Any) -> None:
        saved_open(self)
        self.record_specs = tuple(specs)

    RigPlant.open = open_  # type: ignore[method-assign]
    if setup_cls is not None:
        record.RecordSetup = lambda specs, timebase: setup_cls(specs=specs, timebase=timebase, **setup_kw)  # type: ignore[misc,assignment]
    try:
        yield
    finally:
        RigPlant.open = saved_open  # type: ignore[method-assign]
        record.RecordSetup = saved_setup  # type: ignore[misc]


def resolve(name: str) -> list[Any]:
    from exo_cli.protocol import load_protocol
    from exo_cli.rig.config import StreamEntry

    proto = load_protocol(ROOT / "protocols" / "stoop-8s.toml")
    return record.resolve_streams(
        [StreamEntry(name=name, type="EMG", required=True)], proto.body.emg.channels, source="bench"
    )


def check(args: argparse.Namespace, emu_mode: str, tmp: Path) -> None:
    import h5py

    from exo_cli.trial.streams import read_stream

    name = f"benchemg-{uuid.uuid4().hex[:6]}"
    ov = overrides(args.check_s)
    with publisher(name, args.offset_s) as (t_start, offset):
        specs = resolve(name)
        emu = Emulator(emu_mode, ov)
        try:
            with recording(specs):
                try:
                    res = run_once(emu, ov, recording_clock(), tmp / "check", NoProbe())
                except ExoError as err:  # the writer process stalled (a loaded machine): its file has every row
                    files = sorted((tmp / "check").glob("*.h5"))
                    if not files:
                        raise
                    res = {"path": str(files[0]), "status": "aborted", "reason": str(err)}
        finally:
            emu.close()
    path = Path(res["path"])
    s = read_stream(path, "emg")
    with h5py.File(path) as f:
        t = f["signals/time"][()]
        lsl_t0 = float(f["clock/lsl_time"][0] - f["clock/trial_time"][0])
        kinds = [bytes(k).decode() for k in f["events"]["kind"]]
    k = s.data[:, 0].astype(np.int64)
    truth = t_start + k / RATE - offset - lsl_t0
    err = s.time - truth
    span = float(t[-1] - t[0])
    inside = int(np.count_nonzero((s.time >= t[0]) & (s.time <= t[-1])))
    expected = span * RATE
    print(
        f"\n1. one trial of {span:.1f} s ({res['status']}{': ' + res['reason'] if res['reason'] else ''}), "
        f"8 channels at {RATE:g} Hz, the publisher's clock {offset} s ahead "
        f"(measured offset {np.median(s.clock_offsets[:, 1]):+.6f} s, {s.clock_offsets.shape[0]} pairs)"
    )
    print(
        f"  samples within the trial: {inside} of {expected:.1f} expected "
        f"({100 * (inside - expected) / expected:+.3f} %; target within 0.1 %); {s.samples} recorded in all, "
        f"indices {'consecutive' if np.all(np.diff(k) == 1) else 'NOT consecutive'},"
        f" gaps {s.gaps}, stream-lost events {kinds.count('stream-lost')}"
    )
    print(
        f"  trial time against the truth: max |error| {1e6 * np.max(np.abs(err)):.0f} us, "
        f"median {1e6 * np.median(err):+.0f} us (target within 1 ms)"
    )


def ab(args: argparse.Namespace, emu_mode: str, tmp: Path) -> None:
    schedule = toggle_schedule(args.ab_blocks, args.segment_s)
    seconds = schedule[-1][1] + 1.0
    ov = overrides(seconds)
    name = f"benchemg-{uuid.uuid4().hex[:6]}"
    clock: Any = recording_clock()
    with publisher(name, args.offset_s):
        specs = resolve(name)
        emu = Emulator(emu_mode, ov)
        try:
            with recording(specs, ToggledSetup, schedule=tuple(schedule)):
                try:
                    res = run_once(emu, ov, clock, tmp / "ab", NoProbe())
                except ExoError as err:  # the writer process stalled (a loaded machine): its file has every row
                    files = sorted((tmp / "ab").glob("*.h5"))
                    if not files or not clock.started:
                        raise
                    res = {"path": str(files[0]), "ticks": 10**9, "status": "aborted", "reason": str(err)}
        finally:
            emu.close()
    _, compute, late = read_timing(Path(res["path"]), res["ticks"])
    run = {"late_s": late, "compute_s": compute, "t0": clock.started[-1], "load": np.zeros((0, 6))}
    rows = block_figures(run, schedule, args.guard_s, 1e-3)
    print(
        f"\n2. recording switched on (B) and off (A, A') within one trial of {seconds:.0f} s: "
        f"{len(rows)} blocks of 6 x {args.segment_s:g} s (the first {args.guard_s:g} s of each left out); "
        f"trial {res['status']}{': ' + res['reason'] if res.get('reason') else ''}"
    )
    if len(rows) < 3:
        print("  fewer than 3 whole blocks: no figures")
        return
    for arm in (ARM_OFF, ARM_OFF2, ARM_ON):
        p99 = [r[arm]["p99"] * 1e6 for r in rows]
        late_n = sum(r[arm]["late"] for r in rows)
        print(
            f"  arm {arm:2s} tick compute p99 per block (us): {' '.join(f'{x:.0f}' for x in p99)};"
            f" late > 1 ms: {late_n}"
        )
    print(f"  {'':28s}{'B - A (recording)':>28s}{'A_prime - A (A/A)':>28s}{'A/A 2.5-97.5 %':>22s}   target")
    cells = []
    for arm in (ARM_ON, ARM_OFF2):
        d = np.array([1e6 * (r[arm]["p99"] - r[ARM_OFF]["p99"]) for r in rows])
        cells.append((*median_ci(d), d))
    (mb, lob, hib, _), (ma, loa, hia, da) = cells
    print(
        f"  {'tick compute p99 (us)':28s}{f'{mb:+.1f} [{lob:+.1f}, {hib:+.1f}]':>28s}"
        f"{f'{ma:+.1f} [{loa:+.1f}, {hia:+.1f}]':>28s}"
        f"{f'{np.percentile(da, 2.5):+.1f} .. {np.percentile(da, 97.5):+.1f}':>22s}"
        f"   within 10 us: {verdict(lob, hib, 10.0)}"
    )


def drains(args: argparse.Namespace, tmp: Path) -> None:
    """What recording adds to one drain of the writer (in this process, no emulator): a rig
    file's 100 rows of /signals and /timing appended and flushed (the baseline), against the
    same plus 200 rows of an 8-channel stream appended to /streams/emg (2000 Hz over 0.1 s),
    alternated drain by drain in one file."""
    from exo_cli.trial.schema import SIGNAL_NAMES
    from exo_cli.trial.streams import StreamAppender, StreamMeta
    from exo_cli.trial.writer import SampleBuffer, TrialWriter

    n = args.drains * 100
    buf = SampleBuffer.allocate(1, n, ["signals", "timing"])
    buf.data["signals"][0][:, SIGNAL_NAMES.index("time")] = np.arange(n) / 1000.0
    buf.count = n
    w = TrialWriter(tmp / "drains.h5", {"subject": "S1"}, truth=False, timing=True)
    meta = StreamMeta("emg", "EMG", "bench", RATE, tuple(f"c{j}" for j in range(8)), ("V",) * 8)
    app = StreamAppender.create(w._f, meta, room=w.room.ensure)
    rng = np.random.default_rng(0)
    base: list[float] = []
    rec: list[float] = []
    for i in range(args.drains):
        rows = buf.rows(0, i * 100, (i + 1) * 100)
        block = rng.normal(0, 5e-5, (200, 8))
        stamps = 500.0 + (i * 200 + np.arange(200)) / RATE
        a = time.perf_counter()
        w.append(rows)
        if i % 2:
            app.append(block, stamps, stamps - 500.0)
        w.flush()
        (rec if i % 2 else base).append(time.perf_counter() - a)
    w.close("complete")
    b_, r_ = np.array(base), np.array(rec)
    print(f"\n3. one writer drain (append + flush of a rig file), {args.drains} drains alternated, in this process:")
    for label, x in (("without the stream", b_), ("with 200 x 8 stream rows", r_)):
        print(f"  {label:26s} median {np.median(x) * 1e6:7.0f} us   p99 {np.percentile(x, 99) * 1e6:7.0f} us")
    print(
        f"  ratio of medians {np.median(r_) / np.median(b_):.2f}, "
        f"of p99 {np.percentile(r_, 99) / np.percentile(b_, 99):.2f}"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check-s", type=float, default=30.0)
    ap.add_argument("--ab-blocks", type=int, default=6)
    ap.add_argument("--segment-s", type=float, default=6.0)
    ap.add_argument("--guard-s", type=float, default=1.0)
    ap.add_argument("--offset-s", type=int, default=1234)
    ap.add_argument("--drains", type=int, default=600, help="part 3: writer drains, with and without the stream")
    ap.add_argument("--emulator", choices=("process", "thread"), default="process")
    ap.add_argument("--netns", choices=("auto", "no"), default="auto")
    args = ap.parse_args()
    if args.netns == "auto" and args.emulator == "process" and os.geteuid() == 0 and shutil.which("unshare"):
        cmd = " ".join(f"'{a}'" for a in [sys.executable, __file__, *sys.argv[1:], "--netns", "no"])
        return subprocess.call(["unshare", "--net", "sh", "-c", f"{NETNS_SETUP} && exec {cmd}"])
    load = os.getloadavg()
    print(
        f"bench_lsl_record: {os.cpu_count()} CPUs, load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}, "
        f"emulator in a {args.emulator}, LSLAPICFG {os.environ.get('LSLAPICFG')}",
        flush=True,
    )
    with tempfile.TemporaryDirectory() as tmp:
        if args.check_s > 0:
            check(args, args.emulator, Path(tmp))
        if args.ab_blocks > 0:
            ab(args, args.emulator, Path(tmp))
        if args.drains > 0:
            drains(args, Path(tmp))
    load = os.getloadavg()
    print(f"load average at the end: {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
