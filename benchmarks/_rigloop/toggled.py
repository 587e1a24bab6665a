"""``--ab-blocks``: the LSL outlet switched on and off within one trial (issue 14), its
schedule of mirrored blocks, the sink that opens and drops the outlet, and the paired
differences over blocks with their bootstrap intervals."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from _rigloop.clocks import recording_clock
from _rigloop.common import PROTOCOL, REALTIME
from _rigloop.emulator import Emulator
from _rigloop.helpers import helper, stop_helper
from _rigloop.measure import NoProbe, read_timing, run_once
from _rigloop.report import us
from exo_cli.rig.machine import (
    late_episodes_1ms,
)
from exo_cli.stream.lsl import LslSink, StreamSpec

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
