"""Many simulated trials at once, in memory: the engine of sweeps.

Each variant is a validated protocol (with its overrides), one of its subjects and a seed; all
variants of a batch share the protocol's timing. They run as one batch through the same
controller, plant, supervisor and control loop as ``exo run-trial`` (a single trial is a batch
of one of this code), and come back as in-memory :class:`~exo_cli.trial.reader.Trial` objects
whose signals are exactly what ``run-trial`` would have written (rounded to each channel's
storage precision, as the file stores them), so ``exo analyze``'s functions give the same numbers.
The sample buffer is as long as the trials (sweeps run short trials, whole in memory).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from exo_cli.control.controller import Controller
from exo_cli.plant.sim.plant import SimElement, SimPlant
from exo_cli.protocol.load import Protocol
from exo_cli.protocol.schema import Subject
from exo_cli.run.loop import ControlLoop, ProgressFn, warm_up
from exo_cli.run.session import config_json, now_utc, trial_attrs
from exo_cli.safety import supervisor as sup
from exo_cli.trial.layout import STORAGE
from exo_cli.trial.reader import Event, Trial
from exo_cli.trial.schema import STATUS_ABORTED, STATUS_COMPLETE
from exo_cli.trial.stored import precisions, quantize_rows
from exo_cli.trial.writer import SampleBuffer


@dataclass(frozen=True)
class Variant:
    """One simulated trial of a batch."""

    protocol: Protocol  #: with every override applied (cycles and mode included)
    subject: Subject
    seed: int
    label: str = ""


#: the sample buffer of the last ``run_batch(reuse_buffer=True)``, kept for the next batch
_SPARE: list[SampleBuffer] = []


def sample_buffer(batch: int, ticks: int, groups: list[str], reuse: bool) -> SampleBuffer:
    """A sample buffer for ``batch`` trials of ``ticks`` rows. ``reuse``: the last one kept, if it
    has the groups and the rows and at least the trials (a sweep's worker runs batch after batch,
    and mapping and zeroing a fresh gigabyte cost the kernel about a second, a twentieth of a batch
    of a hundred 10-cycle trials); its old rows need no clearing, as the loop writes every row it
    counts and nothing reads a row it did not count. The trials are copies (SampleBuffer.rows),
    so no trial ever shares the buffer with the next batch."""
    if not reuse:
        _SPARE.clear()
        return SampleBuffer.allocate(batch, ticks, groups)
    old = _SPARE.pop() if _SPARE else None
    if old is None or list(old.data) != groups or old.capacity != ticks or old.end.shape[0] < batch:
        del old  # freed before the new one is mapped
        spare = SampleBuffer.allocate(batch, ticks, groups)
    else:
        spare = old
    _SPARE.append(spare)
    return SampleBuffer(
        data={g: a[:batch] for g, a in spare.data.items()},
        channels=spare.channels,
        capacity=ticks,
        end=np.full(batch, np.iinfo(np.int64).max),
    )


def release_buffer() -> None:
    """Free the sample buffer kept by ``run_batch(reuse_buffer=True)``."""
    _SPARE.clear()


def run_batch(
    variants: Sequence[Variant],
    *,
    truth: bool = False,
    progress: ProgressFn | None = None,
    reuse_buffer: bool = False,
) -> list[Trial]:
    """Simulate every variant as one batch; return one in-memory trial per variant.
    ``reuse_buffer``: run in the last such call's sample buffer (:func:`sample_buffer`), for a
    process that runs batch after batch (a sweep's worker)."""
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
    buffer = sample_buffer(len(variants), timing.n_ticks, groups, reuse_buffer)
    loop = ControlLoop(
        plant,
        controller,
        supervisor,
        timing,
        buffer,
        stop_hold_s=max(b.safety.stop_hold_s for b in bodies),
        progress=progress,
    )
    result = loop.run()
    if STORAGE.compress:  # rounded as the file stores them (layout.as_stored), the whole batch at once
        for g in groups:
            quantize_rows(buffer.data[g], result.rows, precisions(buffer.channels[g]))
    desc = plant.describe()
    created = now_utc()
    trials = []
    for b, v in enumerate(variants):
        rows = buffer.rows(b, 0, int(result.rows[b]))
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
