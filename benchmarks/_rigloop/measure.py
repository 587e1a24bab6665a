"""One measured run: the production session on the rig plant against the emulator, or the
empty tick of the machine's floor, and the figures of its every tick's lateness."""

from __future__ import annotations

import dataclasses
import resource
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from _rigloop.common import CLEAR_S, ENTRY, PROTOCOL, REALTIME
from _rigloop.emulator import Emulator
from exo_cli.rig.machine import (
    late_episodes_1ms,
)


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
        cmd = [
            sys.executable,
            str(ENTRY),
            "--serve-inlet",
            f"exo-{proto.name}-{subj.id}",
            "--cpu",
            str(REALTIME["cpu"]),
        ]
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
