"""The benchmark's tables: the runs side by side, the loop against cyclictest's floor (issue
13's targets), and the pairs without and with the LSL outlet (issue 14's)."""

from __future__ import annotations

from typing import Any

from _rigloop.common import CLEAR_S
from exo_cli.rig.machine import (
    LOOP_COMPUTE_P99_S,
    LOOP_LATE_OVER_FLOOR_PER_10K,
    LOOP_P99_OVER_FLOOR_S,
    LOOP_P999_OVER_FLOOR_S,
    LOOP_RATE_TOLERANCE,
    Floor,
)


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
