"""From a validated sweep file to runs and batches, every point checked before anything runs.

The runs are numbered in a fixed order (points, then subjects, then seeds), so that the same
file always gives the same runs in the same batches: that is what lets a killed sweep resume
and lets parts written by one run of ``exo sweep`` be recognised by the next (the
:attr:`SweepPlan.spec_hash` ties them to the file's content, the protocol's text and the
software version). A batch never mixes timings (``run_batch`` steps one clock for the whole
batch); its size is bounded by the memory its sample buffer takes.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from exo_cli import __version__
from exo_cli.config import to_dict
from exo_cli.errors import ConfigError
from exo_cli.protocol.schema import TimingConfig
from exo_cli.sweep.sampling import count_points, grid_levels, level_bounds, point_values
from exo_cli.sweep.spec import DEFAULT_BATCH_SIZE, LoadedSpec, ResolvedParameter, load_spec
from exo_cli.trial.schema import SIGNALS

#: a batch's samples, the trials' channels as run_batch returns them (the loop's ring beside them is
#: a few MB): (batch, ticks, len(SIGNALS)) float64 (it was 14 * 8 when SIGNALS had
#: 14 channels: force_ref_law made it 15, and batches then took 7 % over MAX_BATCH_BYTES)
BYTES_PER_TICK = len(SIGNALS) * 8
#: at most this much of samples per batch (each worker holds one batch at a time)
MAX_BATCH_BYTES = 1 << 30
#: a larger sweep is almost surely a typo (at ~15 ms of one core per 11 s run: days)
MAX_RUNS = 10_000_000


@dataclass(frozen=True)
class Point:
    """One parameter set: the levels by column, and the protocol overrides they make."""

    index: int
    values: dict[str, Any]
    overrides: dict[str, Any]


@dataclass(frozen=True)
class Run:
    """One simulated trial: a point, a subject, a seed."""

    run: int
    point: int
    subject: str
    seed: int


@dataclass(frozen=True)
class Batch:
    """Runs simulated together (one timing)."""

    index: int
    runs: tuple[Run, ...]
    n_ticks: int
    duration_s: float

    @property
    def simulated_s(self) -> float:
        return len(self.runs) * self.duration_s


@dataclass(frozen=True)
class SweepPlan:
    loaded: LoadedSpec
    points: tuple[Point, ...]
    runs: tuple[Run, ...]
    batches: tuple[Batch, ...]
    batch_size: int
    spec_hash: str

    @property
    def simulated_s(self) -> float:
        """Simulated trial time of the whole sweep (s), for throughput figures."""
        return sum(b.simulated_s for b in self.batches)


def _strip(message: str, protocol_path: Path) -> str:
    prefix = f"{protocol_path}: "
    return message[len(prefix) :] if message.startswith(prefix) else message


def _check_level(loaded: LoadedSpec, p: ResolvedParameter, value: Any) -> None:
    try:
        loaded.build_protocol(p.overrides(value))
    except ConfigError as err:
        label = f" ('{p.column}' = {value!r})" if p.is_scale else ""
        raise ConfigError(f"{loaded.path}: {p.where}{label}: {_strip(str(err), loaded.protocol_path)}") from None


def spec_hash(loaded: LoadedSpec) -> str:
    """SHA-256 of what decides the results: the sweep file's content (not its comments, nor
    its output path), the protocol's text and the software version."""
    spec = to_dict(loaded.spec)
    spec.pop("output", None)
    doc: dict[str, Any] = {"spec": spec, "protocol_toml": loaded.protocol_text, "software_version": __version__}
    if loaded.plant_files:  # --plant-params: other files, other results (absent: the hash of before)
        doc["plant_files"] = {sid: f["sha256"] for sid, f in sorted(loaded.plant_files.items())}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


def build_plan(loaded: LoadedSpec) -> SweepPlan:
    """Every point, run and batch of ``loaded``; each point's protocol is built (and so
    validated) here, so that a bad combination is reported before anything runs."""
    source = str(loaded.path)
    spec = loaded.spec
    params = loaded.parameters
    n_points = count_points(params, spec.sampling)
    n_runs = n_points * len(loaded.subjects) * len(loaded.seeds)
    if n_runs > MAX_RUNS:
        raise ConfigError(
            f"{source}: the sweep has {n_runs:,} runs; at most {MAX_RUNS:,} (fewer levels, samples or seeds)."
        )
    model = spec.model is not None  # an analytic model: no protocol per point
    for p in params:  # clearer messages first: each level alone
        if p.spec.is_input:
            continue
        for v in grid_levels(p, source) if p.kind == "grid" else level_bounds(p):
            _check_level(loaded, p, v)
    points: list[Point] = []
    timings: list[TimingConfig] = []
    for i, values in enumerate(point_values(params, spec.sampling, source)):
        overrides: dict[str, Any] = {}
        for p in params:
            overrides.update(p.overrides(values[p.column]))
        if model:
            points.append(Point(i, values, overrides))
            timings.append(loaded.protocol.body.timing)
            continue
        try:
            proto = loaded.build_protocol(overrides)
        except ConfigError as err:
            shown = ", ".join(f"{k} = {v!r}" for k, v in values.items())
            raise ConfigError(
                f"{source}: the point {shown} is not a valid protocol: {_strip(str(err), loaded.protocol_path)}"
            ) from None
        points.append(Point(i, values, overrides))
        timings.append(proto.body.timing)
    runs: list[Run] = []
    groups: dict[TimingConfig, list[Run]] = {}
    for pt, timing in zip(points, timings, strict=True):
        for sid in loaded.subjects:
            for seed in loaded.seeds:
                run = Run(len(runs), pt.index, sid, seed)
                runs.append(run)
                groups.setdefault(timing, []).append(run)
    size = spec.batch_size or DEFAULT_BATCH_SIZE
    batches: list[Batch] = []
    for timing, members in groups.items():
        ticks = timing.n_ticks
        fit = max(1, MAX_BATCH_BYTES // (ticks * BYTES_PER_TICK)) if not model else max(size, 1)
        if spec.batch_size is not None and spec.batch_size > fit:
            gb = spec.batch_size * ticks * BYTES_PER_TICK / 1e9
            raise ConfigError(
                f"{source}: batch_size = {spec.batch_size} runs of {timing.duration_s:g} s would take {gb:.1f} GB "
                f"of samples per batch; use at most {fit}."
            )
        n = min(size, fit)
        for k in range(0, len(members), n):
            batches.append(Batch(len(batches), tuple(members[k : k + n]), ticks, timing.duration_s))
    return SweepPlan(loaded, tuple(points), tuple(runs), tuple(batches), size, spec_hash(loaded))


def load_plan(path: str | Path, plant_params: Sequence[str] = ()) -> SweepPlan:
    """:func:`~exo_cli.sweep.spec.load_spec` then :func:`build_plan`."""
    return build_plan(load_spec(path, plant_params))
