"""A session: one protocol run on a batch of plants, one trial file per plant.

Builds the plant, controller and supervisor from a validated protocol, opens one
``exo-trial/1`` file per subject, runs the control loop with the writer thread beside it, and
closes each file as ``complete`` or ``aborted`` with its reason.

Memory does not grow with the trial: the loop and the writer share a ring of
:data:`~exo_cli.trial.writer.RING_ROWS` rows, and what is printed afterwards is read back from
the files. Before anything is written, the files' size is estimated (:func:`estimate_bytes`) and
a trial that cannot fit on the output disk is refused. A small reserve file (the ballast) sits
beside the trial files while they are written; if the disk fills anyway, it is deleted so that
each file can be closed whole with the samples of its last good flush.
"""

from __future__ import annotations

import json
import shutil
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

import numpy as np

from exo_cli import __version__
from exo_cli.config import to_dict
from exo_cli.control.controller import Controller
from exo_cli.errors import ExoError, OutputExistsError
from exo_cli.plant.base import Plant
from exo_cli.plant.sim.faults import SimFault
from exo_cli.plant.sim.plant import SimElement, SimPlant
from exo_cli.protocol.load import Protocol
from exo_cli.protocol.schema import ProtocolBody, SafetyConfig, Subject
from exo_cli.run import file_hooks
from exo_cli.run.clock import PacedSimClock, RealTimeClock, SimClock
from exo_cli.run.cues import CueFn, CueSpeaker
from exo_cli.run.loop import ControlLoop, LoopResult, ProgressFn, warm_up
from exo_cli.safety import supervisor as sup
from exo_cli.trial.schema import SIGNALS, STATUS_ABORTED, STATUS_COMPLETE, TIMING, TRUTH
from exo_cli.trial.writer import (
    AS_WRITTEN,
    RING_ROWS,
    STORAGE,
    BackgroundWriter,
    Ballast,
    SampleBuffer,
    Storage,
    TrialWriter,
    copy_room,
    is_disk_full,
)
from exo_cli.trial.writer_process import ProcessWriter

if TYPE_CHECKING:
    from exo_cli.stream.clock import TimeBase
    from exo_cli.stream.lsl import LiveSetup
    from exo_cli.stream.record import RecordSetup

#: exit status of a trial whose files could not be written (a full disk, a failed writer): the
#: motor was stopped first and each file closed ``aborted`` (README, ``exo run-trial --help``)
EXIT_WRITE_FAILED = 4

#: bytes per tick of one closed trial file (compressed, design/trial-format.md "Storage"),
#: measured with benchmarks/bench_storage.py: the simulated plant's /signals + /truth 33.9 (the
#: 10-cycle trial of S1; 36 for the other subjects and faults), the rig's /signals + /timing 41
#: (its timing channels are nanosecond jitter, which hardly compresses)
BYTES_PER_TICK = {"sim": 39.0, "rig": 45.0}
#: the estimate's margin over that: other subjects, seeds and faults compress differently
SIZE_MARGIN = 1.5
#: bytes per tick of a trial file while it is written: uncompressed (exo_cli.trial.writer), the
#: sum of its datasets' item sizes (exact, no margin needed)
RAW_BYTES_PER_TICK = {
    "sim": sum(np.dtype(ch.dtype).itemsize for ch in (*SIGNALS, *TRUTH)),
    "rig": sum(np.dtype(ch.dtype).itemsize for ch in (*SIGNALS, *TIMING)),
}
#: per file: attributes (the protocol's text, the configuration), groups, dataset headers
BYTES_PER_FILE = 256 * 1024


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
    #: tells the subject each cue of the protocol on a real-time run (the rig), from a thread of
    #: its own (exo_cli.run.cues.CueSpeaker); None: no cues
    cue: CueFn | None = None
    #: exo study: extra root attributes of every file (study, condition, run) and the files'
    #: names, one per subject, instead of :func:`trial_filename`'s
    root_attrs: dict[str, Any] = field(default_factory=dict)
    filenames: Sequence[str] | None = None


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
    #: the ring the loop and the writer shared: only its last ``capacity`` rows; the whole trial
    #: is in the files (:func:`tracking_rmse` reads them back)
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
    if opts.filenames is not None:
        paths = [out / name for name in opts.filenames]
    if not opts.force:
        for p in paths:
            if p.exists():
                raise OutputExistsError(f"{p}: the file exists; use --force to overwrite it.")
    timing = body.timing
    check_disk_space(out, paths, timing.n_ticks, plant.kind)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ExoError(f"{out}: cannot create the output folder ({err.strerror}).") from None
    try:
        ballast = Ballast(out, len(paths))
    except OSError as err:
        if is_disk_full(err):
            raise ExoError(
                f"{out}: no room for the trial files ({shutil.disk_usage(out).free / 1e6:.1f} MB free).",
                exit_code=2,
            ) from None
        raise ExoError(f"{out}: cannot write in the output folder ({err.strerror}).") from None
    try:
        return _run(protocol, subjects, opts, plant, paths, ballast, progress, on_event, extra_config)
    finally:
        ballast.release()


def _run(
    protocol: Protocol,
    subjects: Sequence[Subject],
    opts: SessionOptions,
    plant: Plant,
    paths: list[Path],
    ballast: Ballast,
    progress: ProgressFn | None,
    on_event: Callable[[int | None, float, int, str, str], None] | None,
    extra_config: dict[str, Any] | None,
) -> SessionResult:
    """The session's steps, in order: controller and supervisor, the shared ring, one open file
    per subject, the LSL outlet, the writer, the clock, the loop; then each file's status and
    the write failures, each said in one sentence."""
    body = protocol.body
    timing = body.timing
    warm_up()
    safety, controller, supervisor = _control(body, plant, len(subjects))
    groups = _groups(plant)
    in_process = _writer_in_process(opts, plant)
    buffer = SampleBuffer.allocate(len(subjects), min(timing.n_ticks, RING_ROWS), groups, shared=in_process)
    created = now_utc()
    storage = file_storage(plant.kind, in_process)
    writers = _open_writers(protocol, subjects, opts, plant, paths, groups, created, extra_config, storage)
    hooks_after = file_hooks.attach(writers, body, subjects, opts.seed, plant.kind, in_process)  # the sim's EMG
    live = _live(protocol, subjects, opts, plant, paths, created, safety)
    bg = _background_writer(writers, buffer, opts, live, in_process, _record(plant, live))
    clock = _clock(plant, opts, timing.rate_hz, live.timebase)
    speaker = CueSpeaker(timing, opts.cue) if opts.cue is not None and clock.realtime else None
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
        cues=speaker,
        drive_enabled=body.kind != "mvc",  # an MVC protocol never enables the drive (design/emg.md)
    )
    _start_writer(bg, live, clock, len(paths))
    result = _run_loop(loop, bg, len(writers), buffer, timing.rate_hz, speaker)
    statuses = _close_groups(bg, result, timing.tare_s, len(writers))
    _raise_write_failure(bg, ballast, statuses, paths[0].parent)
    try:
        bg.finish(statuses)
    except Exception as err:
        if not (isinstance(bg, BackgroundWriter) and is_disk_full(err)):
            raise
        live.notes.append(_close_on_full_disk(bg, ballast, statuses, paths[0].parent))
    live.notes += file_hooks.run_pending(paths, hooks_after)
    outcomes = [
        TrialOutcome(subject=s.id, path=p, status=st, reason=r, rows=int(result.rows[b]))
        for b, (s, p, (st, r)) in enumerate(zip(subjects, paths, statuses, strict=True))
    ]
    return SessionResult(outcomes=outcomes, loop=result, buffer=buffer, mode=body.controller.mode, notes=live.notes)


def _control(body: ProtocolBody, plant: Plant, n: int) -> tuple[SafetyConfig, Controller, sup.Supervisor]:
    """The safety limits (the rig: the stricter of protocol and rig file), one controller and one
    supervisor for the ``n`` plants of the batch."""
    timing = body.timing
    safety = plant.safety_limits(body.safety)
    controller = Controller([body.controller] * n, [safety] * n, timing.rate_hz)
    supervisor = sup.Supervisor([safety] * n, timing.rate_hz, [body.controller.transmission] * n)
    return safety, controller, supervisor


def _groups(plant: Plant) -> list[str]:
    """The trial file's sampled groups: /signals, and /truth (simulated) or /timing (the rig)."""
    return ["signals"] + (["truth"] if plant.kind == "sim" else []) + (["timing"] if plant.kind == "rig" else [])


def file_storage(plant_kind: str, in_process: bool) -> Storage:
    """How the trial files are written: the simulated plant's writer thread compresses whole
    chunks as it writes (:data:`~exo_cli.trial.layout.AS_WRITTEN`); the rig (a flush every 100
    samples, where a whole chunk is 1 s of them) and any writer process (its files are handed
    over) keep the uncompressed running layout and the copy at close."""
    return STORAGE if in_process or plant_kind == "rig" else AS_WRITTEN


def _writer_in_process(opts: SessionOptions, plant: Plant) -> bool:
    """Whether h5py runs in a process of its own (SessionOptions.writer)."""
    if opts.writer not in ("auto", "thread", "process"):
        raise ValueError(f"unknown writer {opts.writer!r}")
    return opts.writer == "process" or (opts.writer == "auto" and plant.kind == "rig")


def _open_writers(
    protocol: Protocol,
    subjects: Sequence[Subject],
    opts: SessionOptions,
    plant: Plant,
    paths: list[Path],
    groups: list[str],
    created: str,
    extra_config: dict[str, Any] | None,
    storage: Storage,
) -> list[TrialWriter]:
    """One open trial file per subject with its root attributes; on failure none is left."""
    writers: list[TrialWriter] = []
    desc = plant.describe()
    extra = {"command_line": opts.cli, **(extra_config or {})}
    try:
        for b, (s, p) in enumerate(zip(subjects, paths, strict=True)):
            attrs = trial_attrs(
                protocol, s, plant, b, opts.seed, created, config_json(protocol, s, desc, b, opts.seed, extra)
            )
            attrs.update(plant.file_attrs())  # the rig: its drive's protocol and identity (design/drives.md)
            attrs.update(opts.root_attrs)
            writers.append(
                TrialWriter(
                    p,
                    attrs,
                    truth="truth" in groups,
                    timing="timing" in groups,
                    overwrite=opts.force,
                    fsync=opts.fsync,
                    storage=storage,
                )
            )
    except BaseException:
        for w in writers:
            w.abandon()
        raise
    return writers


def _live(
    protocol: Protocol,
    subjects: Sequence[Subject],
    opts: SessionOptions,
    plant: Plant,
    paths: list[Path],
    created: str,
    safety: SafetyConfig,
) -> LiveSetup:
    """The LSL outlet's description and the /clock timebase (exo_cli.stream.lsl)."""
    from exo_cli.stream.lsl import live_setup

    return live_setup(
        stream=opts.stream,
        record_clock=opts.record_clock or opts.stream or bool(getattr(plant, "record_specs", ())),
        protocol=protocol,
        subjects=subjects,
        paths=paths,
        created_utc=created,
        plant_kind=plant.kind,
        safety=safety,
        decimate=opts.stream_decimate or protocol.body.stream.decimate,
        wait_s=opts.stream_wait_s,
    )


def _record(plant: Plant, live: LiveSetup) -> RecordSetup | None:
    """The external LSL streams the rig records (resolved by exo_cli.rig.session.open_rig_plant
    before the drive could be enabled; exo_cli.stream.record), or None."""
    live.notes += list(getattr(plant, "record_notes", ()))
    specs = tuple(getattr(plant, "record_specs", ()))
    if not specs or live.timebase is None:
        return None
    from exo_cli.stream.record import RecordSetup

    return RecordSetup(specs=specs, timebase=live.timebase)


def _background_writer(
    writers: list[TrialWriter],
    buffer: SampleBuffer,
    opts: SessionOptions,
    live: LiveSetup,
    in_process: bool,
    record: RecordSetup | None = None,
) -> BackgroundWriter | ProcessWriter:
    """The writer beside the loop: a process of its own, or a thread, with the LSL sinks and the
    recorder of external streams."""
    from exo_cli.stream.lsl import open_sinks

    specs = [live.spec] if live.spec is not None else []
    tb = live.timebase
    if in_process:
        return ProcessWriter(
            writers, buffer, interval_s=opts.flush_interval_s, sink_specs=specs, timebase=tb, record=record
        )
    sinks, notes = open_sinks(specs)
    live.notes += notes
    bg = BackgroundWriter(
        writers, buffer, interval_s=opts.flush_interval_s, sinks=sinks, clock_pair=tb.pair if tb else None
    )
    if record is not None:
        bg.recorders = [record.open(bg.event_now)]
    return bg


def _clock(plant: Plant, opts: SessionOptions, rate_hz: float, tb: TimeBase | None) -> SimClock | RealTimeClock:
    """The rig's real-time clock, or the simulated plant's (paced at 1x with --realtime); the
    timebase listens to its start."""
    clock: SimClock | RealTimeClock
    if plant.kind == "rig":
        clock = RealTimeClock(rate_hz)
    elif opts.realtime:
        clock = PacedSimClock(rate_hz)
    else:
        clock = SimClock()
    if tb is not None and hasattr(clock, "on_start"):
        clock.on_start.append(tb.listener(getattr(clock, "wall_time", True)))
    return clock


def _start_writer(
    bg: BackgroundWriter | ProcessWriter, live: LiveSetup, clock: SimClock | RealTimeClock, n: int
) -> None:
    """Start the writer (abandoned if it cannot start) and give each file its /clock attributes."""
    try:
        bg.start()
    except BaseException:
        bg.abandon()
        raise
    tb = live.timebase
    if tb is not None:
        for b in range(n):
            ids = {"signals_source_id": live.spec.trials[b].source_id} if live.spec is not None else {}
            bg.set_group_attrs(b, "clock", {**tb.clock_attrs(getattr(clock, "wall_time", True)), **ids})


def _run_loop(
    loop: ControlLoop,
    bg: BackgroundWriter | ProcessWriter,
    n: int,
    buffer: SampleBuffer,
    rate_hz: float,
    speaker: CueSpeaker | None,
) -> LoopResult:
    """Run the loop with SIGINT/SIGTERM stopping it safely; if it fails, every file is closed
    ``aborted`` with what was recorded and the error goes on."""
    if speaker is not None:
        speaker.start()  # before the loop: its real-time settings move this thread off its CPU
    try:
        with _Signals(loop):
            return loop.run()
    except BaseException as err:
        # the motor is already stopped (the loop's finally); keep what was recorded
        for b in range(n):
            bg.event(b, buffer.count / rate_hz, buffer.count, "error", f"run failed: {err}"[:200])
        bg.finish([(STATUS_ABORTED, f"run failed: {err}")] * n)
        raise
    finally:
        if speaker is not None:
            speaker.close()


def _close_groups(
    bg: BackgroundWriter | ProcessWriter, result: LoopResult, tare_s: float, n: int
) -> list[tuple[str, str]]:
    """Each file's /tare (and the rig's /timing) attributes, and its status: complete, or
    aborted with the supervisor's reason."""
    statuses: list[tuple[str, str]] = []
    for b in range(n):
        bg.set_group_attrs(
            b,
            "tare",
            {
                "trunk_angle_zero_rad": float(result.tare_angle_rad[b]),
                "force_offset_n": float(result.tare_force_n[b]),
                "duration_s": float(tare_s),
                "description": "upright tare, drive disabled: subtracted from trunk_angle and force after it",
                **rezero_attrs(result, b),
            },
        )
        if result.timing:
            bg.set_group_attrs(b, "timing", result.timing)
        stop = result.stops[b]
        statuses.append((STATUS_COMPLETE, "") if stop is None else (STATUS_ABORTED, stop.reason))
    return statuses


def _close_on_full_disk(bg: BackgroundWriter, ballast: Ballast, statuses: list[tuple[str, str]], folder: Path) -> str:
    """The disk filled as the files closed (the trial had ended, the motor stopped): the reserve
    set aside for that (:class:`Ballast`) is freed and the files closed again, each with every
    sample; the note returned says so. If even that fails, the files are salvaged to their last
    flush and the run fails in one sentence (:func:`_raise_write_failure`)."""
    ballast.release()
    try:
        bg.close_files(statuses)
    except Exception as err:
        if not is_disk_full(err):
            raise
        bg.error = err
        _raise_write_failure(bg, ballast, statuses, folder)
    note = (
        f"{folder}: the disk filled as the trial files closed; the room set aside for that closed "
        f"them with every sample ({shutil.disk_usage(folder).free / 1e6:.1f} MB free: make room "
        "before the next trial)"
    )
    print(f"note: {note}", file=sys.stderr)
    return note


def _raise_write_failure(
    bg: BackgroundWriter | ProcessWriter, ballast: Ballast, statuses: list[tuple[str, str]], folder: Path
) -> None:
    """If the writer failed (a full disk, a failed process), close what can be closed and say so
    in one sentence (exit status :data:`EXIT_WRITE_FAILED`)."""
    if bg.error is not None and is_disk_full(bg.error):
        reason = "the disk is full: the trial stopped; the file keeps the samples of its last flush"
        ballast.release()  # the room to close each file whole
        broken = bg.salvage(reason)
        kept = "" if broken else "; each file keeps the samples of its last flush, marked aborted"
        lost = f"; {'; '.join(broken)}" if broken else ""
        raise ExoError(
            f"{folder}: the disk is full ({shutil.disk_usage(folder).free / 1e6:.1f} MB free); "
            f"the motor was stopped first{kept}{lost}.",
            exit_code=EXIT_WRITE_FAILED,
        )
    if bg.error is not None and isinstance(bg, ProcessWriter):
        cause = bg.error
        bg.finish(statuses)  # the rows the writer missed, from the shared memory; raises if it cannot
        raise ExoError(
            f"{folder}: the trial writer process failed ({cause}); the motor was stopped first "
            "and every recorded row was written to the files, marked aborted.",
            exit_code=EXIT_WRITE_FAILED,
        )
    if bg.error is not None:
        cause = str(bg.error)
        ballast.release()
        broken = bg.salvage(f"the trial file could not be written ({cause})"[:200])
        lost = f"; {'; '.join(broken)}" if broken else ""
        raise ExoError(
            f"{folder}: writing the trial files failed ({cause}); the motor was stopped first{lost}.",
            exit_code=EXIT_WRITE_FAILED,
        )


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


def check_disk_space(out: Path, paths: Sequence[Path], n_ticks: int, plant_kind: str) -> None:
    """Refuse a trial whose files cannot fit on ``out``'s disk, before anything is written."""
    need = estimate_bytes(n_ticks, len(paths), plant_kind)
    existing = out
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    try:
        free = shutil.disk_usage(existing).free
    except OSError:
        return  # the folder cannot be created either: said when it is made
    # files that --force replaces give their room back
    free += sum(p.stat().st_size for p in paths if p.is_file())
    if need > free:
        raise ExoError(
            f"{out}: the trial files need about {_size(need)} ({len(paths)} file(s) of {n_ticks} samples) "
            f"but the disk has {_size(free)} free; free some space or use --out on another disk.",
            exit_code=2,
        )


def _size(n_bytes: float) -> str:
    return f"{n_bytes / 1e9:.1f} GB" if n_bytes >= 1e9 else f"{n_bytes / 1e6:.1f} MB"


def estimate_bytes(n_ticks: int, files: int, plant_kind: str) -> int:
    """Bytes the trial files of ``n_ticks`` samples need at most: each is written uncompressed
    (:data:`RAW_BYTES_PER_TICK`) and, when it closes, its compressed copy is written beside it
    (:data:`BYTES_PER_TICK` with :data:`SIZE_MARGIN`) before replacing it; every file at once (the
    files close one after another, but all of them are full size by then), and the reserve
    beside them (:class:`~exo_cli.trial.writer.Ballast`)."""
    raw = BYTES_PER_FILE + n_ticks * RAW_BYTES_PER_TICK.get(plant_kind, max(RAW_BYTES_PER_TICK.values()))
    packed = BYTES_PER_FILE + n_ticks * BYTES_PER_TICK.get(plant_kind, max(BYTES_PER_TICK.values())) * SIZE_MARGIN
    # compress_file starts a copy only with copy_room() free: the larger of the two
    per_file = raw + max(packed, copy_room(int(raw)))
    return int(files * (per_file + Ballast.BYTES_PER_FILE))


def tracking_rmse(result: SessionResult, block_rows: int = 1 << 18) -> tuple[float, float, float]:
    """Pooled RMSE (N), peak reference (N) and RMSE in % of it over the in-cycle samples of the
    session's files, as ``exo analyze`` computes them (exo_cli.analysis.tracking: sqrt(mean(e^2))
    and max(force_ref)), read back in blocks of ``block_rows`` so that memory stays bounded."""
    import h5py

    sq, n, peak = 0.0, 0, -np.inf
    for o in result.outcomes:
        with h5py.File(o.path, "r", locking=False) as f:
            sig = f["signals"]
            rows = int(sig["time"].shape[0])
            for i in range(0, rows, block_rows):
                j = min(rows, i + block_rows)
                inside = sig["cycle"][i:j] >= 0
                force, ref = sig["force"][i:j][inside], sig["force_ref"][i:j][inside]
                e = force - ref
                sq += float(np.dot(e, e))
                n += int(e.size)
                if ref.size:
                    peak = max(peak, float(ref.max()))
    if not n:
        return float("nan"), 0.0, float("nan")
    rmse = float(np.sqrt(sq / n))
    return rmse, peak, 100.0 * rmse / peak if peak > 0 else float("nan")
