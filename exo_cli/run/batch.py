"""Many simulated trials at once, in memory: the engine of sweeps.

Each variant is a validated protocol (with its overrides), one of its subjects and a seed; all
variants of a batch share the protocol's timing. They run as one batch through the same
controller, plant, supervisor and control loop as ``exo run-trial`` (a single trial is a batch
of one of this code), and come back as in-memory :class:`~exo_cli.trial.reader.Trial` objects
whose signals are exactly what ``run-trial`` would have written (rounded to each channel's
storage precision, as the file stores them), so ``exo analyze``'s functions give the same numbers.
The loop records into a short ring, whose writer rounds each row into the trials' own arrays as it
comes (:mod:`exo_cli.run.batch_sink`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from exo_cli.control.controller import Controller
from exo_cli.plant.sim.plant import SimElement, SimPlant
from exo_cli.protocol.load import Protocol
from exo_cli.protocol.schema import Subject
from exo_cli.run import batch_memory
from exo_cli.run.batch_sink import BatchSink, ring_rows
from exo_cli.run.loop import ControlLoop, ProgressFn, warm_up
from exo_cli.run.session import config_json, now_utc, trial_attrs
from exo_cli.safety import supervisor as sup
from exo_cli.trial.reader import Event, Trial
from exo_cli.trial.schema import STATUS_ABORTED, STATUS_COMPLETE


@dataclass(frozen=True)
class Variant:
    """One simulated trial of a batch."""

    protocol: Protocol  #: with every override applied (cycles and mode included)
    subject: Subject
    seed: int
    label: str = ""


def release_buffer() -> None:
    """Free the memory kept by ``run_batch(reuse_buffer=True)`` (:mod:`exo_cli.run.batch_memory`)."""
    batch_memory.release()


def run_batch(
    variants: Sequence[Variant],
    *,
    truth: bool = False,
    progress: ProgressFn | None = None,
    reuse_buffer: bool = False,
) -> list[Trial]:
    """Simulate every variant as one batch; return one in-memory trial per variant.
    ``reuse_buffer``: run in the last such call's ring (:mod:`exo_cli.run.batch_memory`), for a
    process that runs batch after batch (a sweep's worker); the trials have arrays of their own."""
    if not variants:
        return []
    timing = variants[0].protocol.body.timing
    for v in variants:
        if v.protocol.body.timing != timing:
            raise ValueError("the variants of one batch must share the protocol's timing")
    warm_up()
    elements = []
    for v in variants:
        index = [s.id for s in v.protocol.subjects].index(v.subject.id)
        elements.append(SimElement(v.protocol.sim_params[v.subject.id], v.subject.motion, v.seed, index))
    plant = SimPlant(elements, timing)
    bodies = [v.protocol.body for v in variants]
    controller = Controller([b.controller for b in bodies], [b.safety for b in bodies], timing.rate_hz)
    supervisor = sup.Supervisor([b.safety for b in bodies], timing.rate_hz, [b.controller.transmission for b in bodies])
    groups = ["signals", "truth"] if truth else ["signals"]
    stop_hold_s = max(b.safety.stop_hold_s for b in bodies)
    hold_ticks = int(math.ceil(stop_hold_s * timing.rate_hz))  # as the loop counts them
    buffer = batch_memory.sample_buffer(len(variants), ring_rows(hold_ticks), groups, reuse_buffer)
    sink = BatchSink(buffer, timing.n_ticks)
    loop = ControlLoop(
        plant,
        controller,
        supervisor,
        timing,
        buffer,
        writer=sink,
        stop_hold_s=stop_hold_s,
        progress=progress,
    )
    result = loop.run()
    sink.drain_now()
    desc = plant.describe()
    created = now_utc()
    trials = []
    for b, v in enumerate(variants):
        n = int(result.rows[b])
        rows = {g: sink.channels(g, b, n) for g in groups}
        stop = result.stops[b]
        config = config_json(v.protocol, v.subject, desc, b, v.seed, {"label": v.label})
        attrs = trial_attrs(v.protocol, v.subject, plant, b, v.seed, created, config)
        attrs.update(
            schema="exo-trial/1",
            status=STATUS_COMPLETE if stop is None else STATUS_ABORTED,
            abort_reason="" if stop is None else stop.reason,
        )
        events = (
            []
            if stop is None
            else [Event(stop.time_s, stop.tick, sup.KINDS.get(stop.code, "safety-stop"), stop.reason)]
        )
        trials.append(
            Trial(
                path=Path(v.label or f"variant-{b}"),
                attrs=attrs,
                signals=rows["signals"],
                truth=rows.get("truth"),
                events=events,
            )
        )
    return trials
