"""A session: one protocol run on a batch of plants, one trial file per plant.

Builds the plant, controller and supervisor from a validated protocol, opens one
``exo-trial/1`` file per subject, runs the control loop with the writer thread beside it, and
closes each file as ``complete`` or ``aborted`` with its reason.
"""

from __future__ import annotations

import json
import signal
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from exo_cli import __version__
from exo_cli.config import to_dict
from exo_cli.control.controller import Controller
from exo_cli.errors import ExoError, OutputExistsError
from exo_cli.plant.base import Plant
from exo_cli.plant.sim.faults import SimFault
from exo_cli.plant.sim.plant import SimElement, SimPlant
from exo_cli.protocol.schema import Protocol, Subject
from exo_cli.run.clock import PacedSimClock, RealTimeClock, SimClock
from exo_cli.run.loop import ControlLoop, LoopResult, ProgressFn, warm_up
from exo_cli.safety import supervisor as sup
from exo_cli.trial.schema import STATUS_ABORTED, STATUS_COMPLETE
from exo_cli.trial.writer import BackgroundWriter, SampleBuffer, TrialWriter
from exo_cli.trial.writer_process import ProcessWriter


@dataclass
class SessionOptions:
    mode: str | None = None  #: closed-loop / open-loop; None: the protocol's
    cycles: int | None = None
    seed: int = 0
    out: Path = Path("trials")
    force: bool = False
    flush_interval_s: float = 0.1
    fsync: bool = False
    cli: dict[str, Any] = field(default_factory=dict)
    faults: Sequence[SimFault] = ()
    #: where h5py runs: "thread" (beside the loop), "process" (its own, over shared memory), or
    #: "auto": a process for a real-time plant (h5py holds the interpreter lock 1.5 ms per
    #: flush), the loop's own thread between ticks for the simulated plant
    writer: str = "auto"
    #: an LSL outlet per trial (exo_cli.stream.lsl; run-trial unless --no-stream), every
    #: ``stream_decimate``-th tick (None: the protocol's ``stream.decimate``)
    stream: bool = False
    stream_decimate: int | None = None
    stream_wait_s: float = 0.0  #: wait this long for a receiver (LabRecorder) before the trial starts
    #: the /clock table (trial time against the LSL clock), when pylsl is there
    record_clock: bool = False
    #: pace the simulated plant at 1x (exo_cli.run.clock.PacedSimClock)
    realtime: bool = False


@dataclass
class TrialOutcome:
    subject: str
    path: Path
    status: str
    reason: str
    rows: int


@dataclass
class SessionResult:
    outcomes: list[TrialOutcome]
    loop: LoopResult
    buffer: SampleBuffer
    mode: str
    notes: list[str] = field(default_factory=list)  #: what the user should know (no LSL stream)


def trial_filename(protocol: Protocol, subject: Subject, mode: str, seed: int, plant: str) -> str:
    suffix = f"seed{seed}" if plant == "sim" else datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return f"{protocol.name}_{subject.id}_{mode}_{plant}_{suffix}.h5"


def effective_protocol(protocol: Protocol, opts: SessionOptions) -> Protocol:
    """The protocol with the command-line overrides applied (cycles, mode)."""
    body = protocol.body
    if opts.cycles is not None:
        body = replace(body, timing=replace(body.timing, cycles=opts.cycles))
    if opts.mode is not None:
        body = replace(body, controller=replace(body.controller, mode=opts.mode))  # type: ignore[arg-type]
    return replace(protocol, body=body)


def sim_plant_for(
    protocol: Protocol, subjects: Sequence[Subject], seed: int, faults: Sequence[SimFault] = ()
) -> SimPlant:
    index = {s.id: i for i, s in enumerate(protocol.subjects)}
    elements = [
        SimElement(params=protocol.sim_params[s.id], motion=s.motion, seed=seed, subject_index=index[s.id])
        for s in subjects
    ]
    return SimPlant(elements, protocol.body.timing, faults)


def config_json(
    protocol: Protocol, subject: Subject, plant_desc: dict[str, Any], b: int, seed: int, extra: dict[str, Any]
) -> str:
    """The fully resolved configuration of trial ``b`` (the file's ``config_json``): the protocol
    with the impedance in its force form (eq. 14; what the analysis reads), the subject, the
    plant's parameters as described by the plant, the seed, and ``extra``."""
    body = to_dict(protocol.body)
    j, d, k = protocol.body.controller.impedance.force_gains()
    body["controller"]["impedance"].update(stiffness_n=k, damping_n_s_per_rad=d, inertia_n_s2_per_rad=j)
    elements = plant_desc.get("elements")
    plant = {**elements[b], "faults": plant_desc.get("faults", [])} if elements else plant_desc
    cfg = {"protocol": body, "subject": to_dict(subject), "plant": plant, "seed": seed, **extra}
    if subject.id in protocol.plant_files:  # --plant-params: the file its plant came from
        cfg["plant_file"] = protocol.plant_files[subject.id]
    return json.dumps(cfg, sort_keys=True, default=str)


def trial_attrs(
    protocol: Protocol, subject: Subject, plant: Plant, b: int, seed: int, created: str, config_json: str
) -> dict[str, Any]:
    """The root attributes of a trial file (design/trial-format.md), less status and schema."""
    body = protocol.body
    return {
        "software_version": __version__,
        "created_utc": created,
        "plant": plant.kind,
        "subject": subject.id,
        "load_kg": float(body.load_kg),
        "control_mode": body.controller.mode,
        "rate_hz": float(body.timing.rate_hz),
        "protocol_toml": protocol.text,
        "config_json": config_json,
        "seed": int(seed) if plant.kind == "sim" else -1,
        "protocol_path": str(protocol.path),
        "cycles": int(body.timing.cycles),
    }


def now_utc() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


class _Signals:
    """SIGTERM and SIGINT stop the trial safely (the files close as ``aborted``)."""

    def __init__(self, loop: ControlLoop) -> None:
        self.loop = loop
        self.previous: dict[int, Any] = {}
        self.received: int | None = None

    def __enter__(self) -> _Signals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self.previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.received = signum
        name = signal.Signals(signum).name
        self.loop.request_stop(sup.INTERRUPT, f"stopped by {name}")

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)


def run_session(
    protocol: Protocol,
    subjects: Sequence[Subject],
    opts: SessionOptions,
    *,
    plant: Plant | None = None,
    progress: ProgressFn | None = None,
    on_event: Callable[[int | None, float, int, str, str], None] | None = None,
    extra_config: dict[str, Any] | None = None,
) -> SessionResult:
    """Run ``subjects`` of ``protocol`` as one batch and write one file per subject."""
    protocol = effective_protocol(protocol, opts)
    body = protocol.body
    mode = body.controller.mode
    if plant is None:
        plant = sim_plant_for(protocol, subjects, opts.seed, opts.faults)
    if plant.batch != len(subjects):
        raise ValueError("one plant per subject")
    out = Path(opts.out)
    paths = [out / trial_filename(protocol, s, mode, opts.seed, plant.kind) for s in subjects]
    if not opts.force:
        for p in paths:
            if p.exists():
                raise OutputExistsError(f"{p}: the file exists; use --force to overwrite it.")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ExoError(f"{out}: cannot create the output folder ({err.strerror}).") from None
    timing = body.timing
    warm_up()
    safety = plant.safety_limits(body.safety)  # the rig: the stricter of protocol and rig file
    controller = Controller([body.controller] * len(subjects), [safety] * len(subjects), timing.rate_hz)
    supervisor = sup.Supervisor(
        [safety] * len(subjects), timing.rate_hz, [body.controller.transmission] * len(subjects)
    )
    groups = ["signals"] + (["truth"] if plant.kind == "sim" else []) + (["timing"] if plant.kind == "rig" else [])
    if opts.writer not in ("auto", "thread", "process"):
        raise ValueError(f"unknown writer {opts.writer!r}")
    in_process = opts.writer == "process" or (opts.writer == "auto" and plant.kind == "rig")
    buffer = SampleBuffer.allocate(len(subjects), timing.n_ticks, groups, shared=in_process)
    created = now_utc()
    writers: list[TrialWriter] = []
    desc = plant.describe()
    extra = {"command_line": opts.cli, **(extra_config or {})}
    try:
        for b, (s, p) in enumerate(zip(subjects, paths, strict=True)):
            attrs = trial_attrs(
                protocol, s, plant, b, opts.seed, created, config_json(protocol, s, desc, b, opts.seed, extra)
            )
            writers.append(
                TrialWriter(
                    p, attrs, truth="truth" in groups, timing="timing" in groups, overwrite=opts.force, fsync=opts.fsync
                )
            )
    except BaseException:
        for w in writers:
            w.abandon()
        raise
    from exo_cli.stream.lsl import live_setup, open_sinks

    live = live_setup(
        stream=opts.stream, record_clock=opts.record_clock or opts.stream, protocol=protocol, subjects=subjects,
        paths=paths, created_utc=created, plant_kind=plant.kind, safety=safety,
        decimate=opts.stream_decimate or body.stream.decimate, wait_s=opts.stream_wait_s,
    )
    specs = [live.spec] if live.spec is not None else []
    tb = live.timebase
    bg: BackgroundWriter | ProcessWriter
    if in_process:
        bg = ProcessWriter(writers, buffer, interval_s=opts.flush_interval_s, sink_specs=specs, timebase=tb)
    else:
        sinks, notes = open_sinks(specs)
        live.notes += notes
        bg = BackgroundWriter(
            writers, buffer, interval_s=opts.flush_interval_s, sinks=sinks, clock_pair=tb.pair if tb else None
        )
    clock: SimClock | RealTimeClock
    if plant.kind == "rig":
        clock = RealTimeClock(timing.rate_hz)
    else:
        clock = PacedSimClock(timing.rate_hz) if opts.realtime else SimClock()
    if tb is not None and hasattr(clock, "on_start"):
        clock.on_start.append(tb.listener(getattr(clock, "wall_time", True)))
    loop = ControlLoop(
        plant,
        controller,
        supervisor,
        timing,
        buffer,
        writer=bg,
        clock=clock,
        stop_hold_s=safety.stop_hold_s,
        progress=progress,
        on_event=on_event,
    )
    try:
        bg.start()
    except BaseException:
        bg.abandon()
        raise
    if tb is not None:
        for b in range(len(paths)):
            ids = {"signals_source_id": live.spec.trials[b].source_id} if live.spec is not None else {}
            bg.set_group_attrs(b, "clock", {**tb.clock_attrs(getattr(clock, "wall_time", True)), **ids})
    try:
        with _Signals(loop):
            result = loop.run()
    except BaseException as err:
        # the motor is already stopped (the loop's finally); keep what was recorded
        for b in range(len(writers)):
            bg.event(b, buffer.count / timing.rate_hz, buffer.count, "error", f"run failed: {err}"[:200])
        bg.finish([(STATUS_ABORTED, f"run failed: {err}")] * len(writers))
        raise
    statuses: list[tuple[str, str]] = []
    for b in range(len(writers)):
        bg.set_group_attrs(
            b,
            "tare",
            {
                "trunk_angle_zero_rad": float(result.tare_angle_rad[b]),
                "force_offset_n": float(result.tare_force_n[b]),
                "duration_s": float(timing.tare_s),
                "description": "upright tare, drive disabled: subtracted from trunk_angle and force after it",
                **rezero_attrs(result, b),
            },
        )
        if result.timing:
            bg.set_group_attrs(b, "timing", result.timing)
        stop = result.stops[b]
        statuses.append((STATUS_COMPLETE, "") if stop is None else (STATUS_ABORTED, stop.reason))
    if bg.error is not None and isinstance(bg, ProcessWriter):
        cause = bg.error
        bg.finish(statuses)  # the rows the writer missed, from the shared memory; raises if it cannot
        raise ExoError(
            f"{paths[0].parent}: the trial writer process failed ({cause}); the motor was stopped first "
            "and every recorded row was written to the files, marked aborted."
        )
    if bg.error is not None:
        bg.abandon()
        raise ExoError(f"{paths[0].parent}: writing the trial files failed ({bg.error}); the motor was stopped first.")
    bg.finish(statuses)
    outcomes = [
        TrialOutcome(subject=s.id, path=p, status=st, reason=r, rows=int(result.rows[b]))
        for b, (s, p, (st, r)) in enumerate(zip(subjects, paths, statuses, strict=True))
    ]
    return SessionResult(outcomes=outcomes, loop=result, buffer=buffer, mode=mode, notes=live.notes)


def rezero_attrs(result: LoopResult, b: int) -> dict[str, Any]:
    """The load-cell re-zeros of the rests between blocks (``timing.block_cycles``), as /tare
    attributes: one value per re-zero, in time order (none without rests)."""
    if not result.rezeros:
        return {}
    return {
        "rezero_time_s": np.array([r[0] for r in result.rezeros]),
        "rezero_tick": np.array([r[1] for r in result.rezeros], dtype=np.int64),
        "rezero_force_offset_n": np.array([r[2][b] for r in result.rezeros]),
        "rezero_change_n": np.array([r[3][b] for r in result.rezeros]),
        "rezero_upright_angle_rad": np.array([r[4][b] for r in result.rezeros]),
        "rezero_description": (
            "load-cell re-zero at the end of each standing rest, drive disabled: the force offset "
            "subtracted from then on, its change, and the mean upright trunk angle (IMU zero not "
            "re-applied: a check only)"
        ),
    }


def tracking_rmse(buffer: SessionResult | SampleBuffer) -> tuple[float, float, float]:
    """Pooled RMSE (N), peak reference (N) and RMSE in % of it over the in-cycle samples, with
    ``exo analyze``'s functions (exo_cli.analysis.tracking)."""
    from exo_cli.analysis.tracking import peak_ref_n, rmse_n

    buf = buffer.buffer if isinstance(buffer, SessionResult) else buffer
    cycle = buf.column("signals", "cycle")
    force = buf.column("signals", "force")
    force_ref = buf.column("signals", "force_ref")
    parts = [
        (force[b, : int(buf.end[b])], force_ref[b, : int(buf.end[b])], cycle[b, : int(buf.end[b])] >= 0)
        for b in range(cycle.shape[0])
    ]
    f = np.concatenate([p[0][p[2]] for p in parts])
    r = np.concatenate([p[1][p[2]] for p in parts])
    if not f.size:
        return float("nan"), 0.0, float("nan")
    rmse, peak = rmse_n(f, r), peak_ref_n(r)
    return rmse, peak, 100.0 * rmse / peak if peak > 0 else float("nan")
