"""The sweep file (TOML), validated on load like a protocol file.

Example (``protocols/sweep-friction.toml`` is a complete one)::

    name = "friction"
    protocol = "stoop-8s.toml"        # relative to this file
    mode = "closed-loop"              # optional: the protocol's controller.mode otherwise
    cycles = 1                        # optional: the protocol's timing.cycles otherwise
    subjects = "all"                  # or ["S1", "S3"]
    replicates = 2                    # seeds 0 and 1 (or seeds = [0, 7, 11])
    batch_size = 100                  # runs simulated together in one batch (default 100)
    output = "sweep-friction.parquet" # relative to the working directory; --out wins
    metrics = ["tracking.rmse_n", "hysteresis.loop_area_an_mean"]   # default: DEFAULT_METRICS

    [sampling]                        # only with random parameters
    samples = 200                     # random draws (jointly over the random parameters)
    seed = 7
    method = "random"                 # or "latin-hypercube"

    [[parameters]]                    # a grid: values = [...] or start/stop/num
    path = "plant.cable.mu"
    start = 0.05
    stop = 0.20
    num = 4
    spacing = "linear"                # or "log"

    [[parameters]]                    # several protocol values scaled together
    name = "pid_gain_scale"
    scale = ["controller.pid.kp_rad_s_per_n", "controller.pid.ki_rad_s2_per_n"]
    values = [0.5, 1.0, 2.0]

    [[parameters]]                    # random: uniform, log-uniform or normal (within bounds)
    path = "plant.imu.latency_s"
    distribution = "uniform"
    low = 0.005
    high = 0.015

The runs are every combination of the grid levels, times the random samples (if any), times the
subjects, times the seeds. ``path`` is any dotted key path of the protocol
(:mod:`exo_cli.protocol.overrides`): ``controller.pid.kp_rad_s_per_n``, ``plant.cable.mu``
(every subject's plant), ``subjects.*.motion.peak_angle_rad``, ``subjects.S2.plant.cable.mu``,
``timing.cycles``, ``controller.mode``, ``safety.max_force_n`` ... A ``scale`` parameter
multiplies each listed value as the protocol (and, for plant values, each subject) sets it; its
column is its ``name``. A path that does not exist, a value out of its range, a plant value that
every subject sets again (so that sweeping it at protocol level would change nothing) or an
unknown metric is one sentence naming the file and the key (exit status 2), before anything
runs.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from statistics import NormalDist
from typing import Any, Literal, get_args, get_origin, get_type_hints

from exo_cli.config import from_mapping, param, read_toml
from exo_cli.errors import ConfigError
from exo_cli.plant.sim.params import SimParams
from exo_cli.protocol.load import Protocol, protocol_from_table
from exo_cli.protocol.overrides import has_path
from exo_cli.protocol.schema import ProtocolBody, Subject

#: every number of design/metrics.md for one run (the ``files[i]`` block of ``exo-analysis/1``),
#: by dotted name, with its column type in the sweep table
METRICS: dict[str, str] = {
    "tracking.rmse_n": "float64",
    "tracking.mae_n": "float64",
    "tracking.max_abs_error_n": "float64",
    "tracking.bias_n": "float64",
    "tracking.peak_ref_n": "float64",
    "tracking.rmse_pct_peak": "float64",
    "linearity.force.slope_n": "float64",
    "linearity.force.intercept_n": "float64",
    "linearity.force.r2": "float64",
    "linearity.force_ref.slope_n": "float64",
    "linearity.force_ref.intercept_n": "float64",
    "linearity.force_ref.r2": "float64",
    "linearity.slope_ratio": "float64",
    "linearity.design_stiffness_n": "float64",
    "linearity.slope_deviation_pct": "float64",
    "hysteresis.loop_area_an_mean": "float64",
    "hysteresis.loop_area_an_sd": "float64",
    "hysteresis.max_branch_gap_a": "float64",
    "hysteresis.branch_ratio": "float64",
    "hysteresis.higher_branch": "string",
    "complete_cycles": "int64",
}

#: kept when the sweep file names no metrics: the tracking error, the spring, the loop width
DEFAULT_METRICS: tuple[str, ...] = (
    "tracking.rmse_n",
    "tracking.rmse_pct_peak",
    "tracking.mae_n",
    "tracking.max_abs_error_n",
    "tracking.bias_n",
    "linearity.force.slope_n",
    "linearity.force.r2",
    "linearity.slope_deviation_pct",
    "hysteresis.loop_area_an_mean",
    "hysteresis.max_branch_gap_a",
    "hysteresis.branch_ratio",
    "hysteresis.higher_branch",
    "complete_cycles",
)

#: the columns every sweep table has besides the parameters and the metrics
RUN_COLUMNS: dict[str, str] = {"run": "int64", "point": "int64", "subject": "string", "seed": "int64"}
STATUS_COLUMNS: dict[str, str] = {"status": "string", "abort_reason": "string"}

DEFAULT_BATCH_SIZE = 100

Kind = Literal["grid", "random"]


def _fmt(value: Any) -> str:
    return f'"{value}"' if isinstance(value, str) else repr(value)


@dataclass(frozen=True)
class ParameterSpec:
    """One ``[[parameters]]`` table: what it sets (``path``, or ``scale`` with ``name``) and its
    levels (``values``, ``start``/``stop``/``num``, or a ``distribution``)."""

    path: str | None = param(None, "dotted key path of a protocol or plant value")
    name: str | None = param(None, "column name of a scale parameter")
    scale: tuple[str, ...] | None = param(None, "dotted key paths multiplied by the value")
    values: list[Any] | None = param(None, "grid: the values, in order")
    start: float | None = param(None, "grid: first value")
    stop: float | None = param(None, "grid: last value (included)")
    num: int | None = param(None, "grid: number of values", ge=1, le=100_000)
    spacing: Literal["linear", "log"] = param("linear", "grid: even steps or even ratios")
    distribution: Literal["uniform", "log-uniform", "normal"] | None = param(
        None, "random: the distribution of the draws"
    )
    low: float | None = param(None, "random: lower bound")
    high: float | None = param(None, "random: upper bound")
    mean: float | None = param(None, "normal: mean (before truncation to [low, high])")
    sd: float | None = param(None, "normal: standard deviation", gt=0)

    def __post_init__(self) -> None:
        if self.path is not None and self.scale is not None:
            raise ConfigError("give either path (one value) or scale with name (values scaled together)")
        if self.path is None and self.scale is None and not self.name:
            raise ConfigError("give either path (one value) or scale with name (values scaled together)")
        if self.scale is not None or self.path is None:
            if self.scale is not None and not self.scale:
                raise ConfigError("scale is empty: list the dotted key paths to scale")
            if not self.name:
                raise ConfigError("name is missing: a scale parameter needs a column name")
            if "." in self.name or not all(c.isalnum() or c in "-_" for c in self.name):
                raise ConfigError(
                    f"name must be letters, digits, - or _ (no dots: dotted names are key paths), not {_fmt(self.name)}"
                )
        elif self.name is not None:
            raise ConfigError("name is only used with scale (a path parameter's column is its path)")
        grid_range = self.start is not None or self.stop is not None or self.num is not None
        kinds = [self.values is not None, grid_range, self.distribution is not None]
        if sum(kinds) == 0 and self.path is not None and self.path.partition(".")[0] in ("plant", "subjects"):
            # no levels: design/plant.md's range, drawn (SweepSpec fills it in; params.plant_spread)
            self._check_distribution()
            return
        if sum(kinds) != 1:
            raise ConfigError("give exactly one of values = [...], start/stop/num, or distribution")
        if self.values is not None:
            if not self.values:
                raise ConfigError("values is empty")
            for i, v in enumerate(self.values):
                if not isinstance(v, (int, float, str, bool)):
                    raise ConfigError(f"values[{i}] must be a number, a string or true/false, not {_fmt(v)}")
            if len({(type(v), v) for v in self.values}) != len(self.values):
                raise ConfigError("values lists a value twice")
        if grid_range:
            for key in ("start", "stop", "num"):
                if getattr(self, key) is None:
                    raise ConfigError(f"{key} is missing (a grid range needs start, stop and num)")
            if self.spacing == "log" and (self.start <= 0 or self.stop <= 0):  # type: ignore[operator]
                raise ConfigError('spacing = "log" needs start and stop greater than 0')
            if self.num == 1 and self.start != self.stop:
                raise ConfigError("num = 1 needs start equal to stop")
        elif self.spacing != "linear":
            raise ConfigError("spacing is only used with start/stop/num")
        self._check_distribution()

    def _check_distribution(self) -> None:
        d = self.distribution
        if d is None:
            for key in ("low", "high", "mean", "sd"):
                if getattr(self, key) is not None:
                    raise ConfigError(f"{key} is only used with a distribution")
            return
        if self.low is None or self.high is None:
            raise ConfigError(f"a {d} distribution needs low and high bounds")
        if not self.low < self.high:
            raise ConfigError(f"low must be less than high, not {self.low:g} and {self.high:g}")
        if d == "normal":
            if self.mean is None or self.sd is None:
                raise ConfigError("a normal distribution needs mean and sd")
            dist = NormalDist(self.mean, self.sd)
            if dist.cdf(self.high) - dist.cdf(self.low) < 1e-6:
                raise ConfigError(
                    "low and high leave almost none of the normal distribution (move them nearer the mean)"
                )
        else:
            for key in ("mean", "sd"):
                if getattr(self, key) is not None:
                    raise ConfigError(f'{key} is only used with distribution = "normal"')
            if d == "log-uniform" and self.low <= 0:
                raise ConfigError("a log-uniform distribution needs low greater than 0")

    @property
    def kind(self) -> Kind:
        return "random" if self.distribution is not None else "grid"

    @property
    def is_input(self) -> bool:
        """An input of an analytic ``model`` (a name, no protocol path)."""
        return self.path is None and self.scale is None

    @property
    def levels_given(self) -> bool:
        return self.values is not None or self.start is not None or self.distribution is not None

    @property
    def column(self) -> str:
        return str(self.name) if self.path is None else str(self.path)


@dataclass(frozen=True)
class SamplingSpec:
    """``[sampling]``: how many random draws, from which seed, by which method."""

    samples: int | None = param(None, "random draws, jointly over the random parameters", ge=1, le=10_000_000)
    seed: int = param(0, "seed of the draws (not of the simulated plant)", ge=0)
    method: Literal["random", "latin-hypercube", "sobol"] = param(
        "random",
        "independent draws, a Latin hypercube, or Saltelli's design for Sobol' indices (SALib.sample.sobol: "
        "samples x (parameters + 2) points; exo analyze --sensitivity)",
    )


@dataclass(frozen=True)
class SweepSpec:
    """The sweep file, key by key (see the module docstring)."""

    protocol: str = param("", "protocol file, relative to the sweep file")
    name: str = param("", "sweep name (default: the file name)")
    description: str = param("", "free text")
    mode: Literal["closed-loop", "open-loop"] | None = param(None, "the protocol's controller.mode otherwise")
    cycles: int | None = param(None, "the protocol's timing.cycles otherwise", ge=1, le=10_000)
    subjects: Any = param("all", '"all" or a list of subject ids')
    replicates: int | None = param(None, "seeds 0 .. replicates-1 (default 1)", ge=1, le=1_000_000)
    seeds: tuple[int, ...] | None = param(None, "the seeds of the simulated plant")
    batch_size: int | None = param(None, "runs simulated together (default 100, less if memory needs)", ge=1, le=5000)
    output: str | None = param(None, "the Parquet table, relative to the working directory")
    metrics: tuple[str, ...] | None = param(None, "dotted metric names (default DEFAULT_METRICS)")
    sampling: SamplingSpec | None = param(None, "random draws")
    parameters: tuple[ParameterSpec, ...] = param((), "the swept parameters")
    model: str | None = param(
        None,
        "module:function of an analytic model run in place of the simulated trial (inputs by name; tests, "
        "checks of the sampling and analysis)",
    )

    def __post_init__(self) -> None:
        if self.model is not None:
            self._check_model()
        if not self.protocol:
            raise ConfigError("protocol is missing: name the protocol file (relative to this file)")
        for i, p in enumerate(self.parameters):
            if p.is_input and self.model is None:
                raise ConfigError(
                    f"parameters[{i}] has neither path nor scale (only a model's inputs have a name alone)"
                )
        if any(not p.levels_given for p in self.parameters):
            object.__setattr__(self, "parameters", tuple(_default_range(i, p) for i, p in enumerate(self.parameters)))
        s = self.subjects
        if isinstance(s, str):
            if s != "all":
                raise ConfigError(f'subjects must be "all" or a list of subject ids, not {_fmt(s)}')
        elif isinstance(s, list):
            if not s or not all(isinstance(x, str) for x in s):
                raise ConfigError('subjects must be "all" or a non-empty list of subject ids')
            if len(set(s)) != len(s):
                raise ConfigError("subjects lists a subject twice")
        else:
            raise ConfigError(f'subjects must be "all" or a list of subject ids, not {_fmt(s)}')
        if self.replicates is not None and self.seeds is not None:
            raise ConfigError("give replicates or seeds, not both")
        if self.seeds is not None:
            if not self.seeds:
                raise ConfigError("seeds is empty")
            if any(x < 0 for x in self.seeds):
                raise ConfigError("seeds must be 0 or more")
            if len(set(self.seeds)) != len(self.seeds):
                raise ConfigError("seeds lists a seed twice")
        if self.metrics is not None:
            if not self.metrics:
                raise ConfigError("metrics is empty (leave it out for the default set)")
            for m in self.metrics:
                if m not in METRICS and self.model is None:
                    raise ConfigError(f"metrics: {_fmt(m)} is not a metric (known: {', '.join(METRICS)})")
            if len(set(self.metrics)) != len(self.metrics):
                raise ConfigError("metrics lists a metric twice")
        if self.output is not None and not self.output.endswith(".parquet"):
            raise ConfigError(f"output must be a .parquet file, not {_fmt(self.output)}")
        columns = [p.column for p in self.parameters]
        dup = sorted({c for c in columns if columns.count(c) > 1})
        if dup:
            raise ConfigError(f"parameters: {dup[0]} is swept twice")
        randoms = [p for p in self.parameters if p.kind == "random"]
        samples = self.sampling.samples if self.sampling else None
        if randoms and samples is None:
            raise ConfigError(f"sampling.samples is missing: parameter {randoms[0].column} has a distribution")
        if self.sampling is not None and not randoms:
            raise ConfigError("[sampling] is only used with random parameters (a distribution)")
        if self.sampling is not None and self.sampling.method == "sobol":
            grids = [p.column for p in self.parameters if p.kind == "grid"]
            if grids:
                raise ConfigError(
                    f'sampling.method = "sobol" draws every parameter (Saltelli\'s design); {grids[0]} is a grid'
                )
            if len(randoms) < 2:
                raise ConfigError('sampling.method = "sobol" needs at least 2 random parameters')

    def _check_model(self) -> None:
        module, _, fn = str(self.model).partition(":")
        if not module or not fn:
            raise ConfigError(f"model must be module:function, not {_fmt(self.model)}")
        for i, p in enumerate(self.parameters):
            if not p.is_input:
                raise ConfigError(f"parameters[{i}]: a model's inputs have a name alone (no path or scale)")
        if not self.metrics:
            raise ConfigError("metrics is missing: name the outcomes the model returns")

    @property
    def seed_list(self) -> tuple[int, ...]:
        if self.seeds is not None:
            return self.seeds
        return tuple(range(self.replicates or 1))

    @property
    def metric_list(self) -> tuple[str, ...]:
        return self.metrics or DEFAULT_METRICS


def _default_range(i: int, p: ParameterSpec) -> ParameterSpec:
    """A parameter given without levels: uniform over design/plant.md's range of its plant key
    (:func:`exo_cli.plant_params.plant_spread`)."""
    if p.levels_given:
        return p
    from exo_cli.plant_params import plant_spread

    path = str(p.path)
    keys = path.split(".")
    plant_key = ".".join(keys[1:]) if keys[0] == "plant" else ".".join(keys[3:]) if keys[2:3] == ["plant"] else ""
    try:
        lo, hi = plant_spread(plant_key)
    except KeyError:
        raise ConfigError(
            f"parameters[{i}]: '{path}' has no range in design/plant.md; give its levels "
            "(values, start/stop/num or a distribution with low and high)"
        ) from None
    return replace(p, distribution="uniform", low=lo, high=hi)


# --- dotted key paths ---------------------------------------------------------------------


@dataclass(frozen=True)
class Leaf:
    """A protocol value a dotted path reaches: its type and, for plant values, where it sits."""

    path: str
    tp: Literal["float", "int", "bool", "str", "choice"]
    choices: tuple[Any, ...] = ()
    unit: str = ""
    #: ``None``: a protocol-level value; ``"*"``: every subject's; else one subject id
    subject: str | None = None
    #: the keys after ``subjects.X.`` (or the whole path for protocol-level values)
    rest: tuple[str, ...] = ()

    @property
    def numeric(self) -> bool:
        return self.tp in ("float", "int")

    @property
    def per_subject(self) -> bool:
        """A value each subject may hold differently (plant or subject keys)."""
        return self.subject is not None or self.rest[0] == "plant"


_HINTS: dict[type[Any], dict[str, Any]] = {}


def _hints(cls: type[Any]) -> dict[str, Any]:
    """``get_type_hints``, cached (it evaluates every string annotation on each call)."""
    if cls not in _HINTS:
        _HINTS[cls] = get_type_hints(cls)
    return _HINTS[cls]


def _strip_optional(tp: Any) -> Any:
    if get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        return args[0] if len(args) == 1 else tp
    return tp


def resolve_path(path: str, protocol: Protocol) -> Leaf:
    """The value ``path`` names in ``protocol``'s schema (the plant under ``plant``); raises
    ``ConfigError`` (a phrase, without the file name) naming the first key that does not exist."""
    keys = path.split(".")
    if not path or not all(keys):
        raise ConfigError(f"'{path}' is not a dotted key path")
    subject: str | None = None
    cls: type[Any] = ProtocolBody
    rest = keys
    if keys[0] == "subjects":
        ids = [s.id for s in protocol.subjects]
        if len(keys) < 3:
            raise ConfigError(f"'{path}' needs subjects.ID.key or subjects.*.key")
        if keys[1] != "*" and keys[1] not in ids:
            raise ConfigError(f"'{path}': no subject '{keys[1]}' in the protocol (subjects: {', '.join(ids)})")
        if keys[2] == "id":
            raise ConfigError(f"'{path}': a subject's id cannot be swept")
        subject, cls, rest = keys[1], Subject, keys[2:]
    where: list[str] = keys[: len(keys) - len(rest)]
    for i, key in enumerate(rest):
        fields = {f.name: f for f in dataclasses.fields(cls)}
        here = ".".join(where) or "the protocol"
        if key not in fields:
            raise ConfigError(f"'{path}': '{key}' is not a key of {here} (known there: {', '.join(sorted(fields))})")
        where.append(key)
        tp = _strip_optional(_hints(cls)[key])
        last = i == len(rest) - 1
        if key == "plant" and cls in (ProtocolBody, Subject):
            tp = SimParams
        if dataclasses.is_dataclass(tp):
            if last:
                known = ", ".join(f.name for f in dataclasses.fields(tp))
                raise ConfigError(f"'{path}' is a table, not a value (its keys: {known})")
            cls = tp  # type: ignore[assignment]
            continue
        if not last:
            raise ConfigError(f"'{path}': {'.'.join(where)} is a value, not a table")
        origin = get_origin(tp)
        unit = str(fields[key].metadata.get("unit", ""))
        if origin is Literal:
            return Leaf(path, "choice", get_args(tp), unit, subject, tuple(rest))
        names = {float: "float", int: "int", bool: "bool", str: "str"}
        if tp not in names:
            raise ConfigError(f"'{path}' is a list or a table of the protocol and cannot be swept")
        return Leaf(path, names[tp], (), unit, subject, tuple(rest))  # type: ignore[arg-type]
    raise ConfigError(f"'{path}' is not a dotted key path")  # pragma: no cover (rest is never empty)


def _getpath(obj: Any, keys: tuple[str, ...]) -> Any:
    for key in keys:
        obj = obj.get(key) if isinstance(obj, dict) else getattr(obj, key)
        if obj is None:
            return None
    return obj


def protocol_value(protocol: Protocol, leaf: Leaf, subject_id: str | None) -> Any:
    """The value ``leaf`` has in the validated ``protocol`` (for ``subject_id``'s plant or
    motion when the value is per subject)."""
    if not leaf.per_subject:
        return _getpath(protocol.body, leaf.rest)
    assert subject_id is not None
    if leaf.rest[0] == "plant":
        return _getpath(protocol.sim_params[subject_id], leaf.rest[1:])
    return _getpath(protocol.subject(subject_id), leaf.rest)


@dataclass(frozen=True)
class ResolvedParameter:
    """A ``[[parameters]]`` entry checked against the protocol: its column, its targets, and
    how a level turns into protocol overrides."""

    index: int
    spec: ParameterSpec
    targets: tuple[Leaf, ...]
    #: scale parameters: each target's protocol value per subject id (``None`` key: protocol level)
    bases: tuple[dict[str | None, float], ...] = ()
    subjects: tuple[str, ...] = ()

    @property
    def column(self) -> str:
        return self.spec.column

    @property
    def kind(self) -> Kind:
        return self.spec.kind

    @property
    def is_scale(self) -> bool:
        return self.spec.scale is not None

    @property
    def dtype(self) -> str:
        """Column type in the sweep table."""
        if self.is_scale or self.spec.is_input:
            return "float64"
        return {"float": "float64", "int": "int64", "bool": "bool"}.get(self.targets[0].tp, "string")

    @property
    def log(self) -> bool:
        """Levels evenly spread on a log axis (for figures and quantile bins)."""
        return self.spec.spacing == "log" or self.spec.distribution == "log-uniform"

    @property
    def unit(self) -> str:
        return "1" if self.is_scale or self.spec.is_input else self.targets[0].unit

    @property
    def where(self) -> str:
        return f"parameters[{self.index}]"

    def convert(self, value: Any) -> Any:
        """A level as the column and the protocol hold it: ints of float keys become floats,
        draws of integer keys are rounded."""
        tp = "float" if self.is_scale or self.spec.is_input else self.targets[0].tp
        if tp == "float" and isinstance(value, int) and not isinstance(value, bool):
            return float(value)
        if tp == "int" and isinstance(value, float):
            return round(value)
        return value

    def overrides(self, value: Any) -> dict[str, Any]:
        """The dotted-path overrides that set this parameter to ``value`` (already converted)."""
        if self.spec.is_input:
            return {}
        if not self.is_scale:
            return {self.targets[0].path: value}
        out: dict[str, Any] = {}
        for leaf, base in zip(self.targets, self.bases, strict=True):
            if not leaf.per_subject:
                out[leaf.path] = base[None] * value
            else:
                tail = ".".join(leaf.rest)
                for sid in self.subjects:
                    if sid in base:
                        out[f"subjects.{sid}.{tail}"] = base[sid] * value
        return out

    def metadata(self) -> dict[str, Any]:
        """What the sweep table's metadata says of this column."""
        s = self.spec
        return {
            "column": self.column,
            "kind": self.kind,
            "paths": [t.path for t in self.targets],
            "scale": self.is_scale,
            "unit": self.unit,
            "dtype": self.dtype,
            "log": self.log,
            "distribution": s.distribution,
            "spacing": s.spacing if s.distribution is None else None,
            "low": s.low,
            "high": s.high,
        }


def _resolve_parameter(
    i: int, p: ParameterSpec, protocol: Protocol, subjects: tuple[str, ...], source: str
) -> ResolvedParameter:
    where = f"{source}: parameters[{i}]"
    if p.is_input:
        return ResolvedParameter(i, p, (), (), subjects)
    paths = p.scale if p.scale is not None else (str(p.path),)
    leaves: list[Leaf] = []
    for path in paths:
        try:
            leaf = resolve_path(path, protocol)
        except ConfigError as err:
            raise ConfigError(f"{where}: {err}.") from None
        if leaf.subject not in (None, "*") and leaf.subject not in subjects:
            raise ConfigError(f"{where}: '{path}' sets subject {leaf.subject}, which this sweep does not run.")
        if p.scale is None and leaf.subject is None and leaf.rest[0] == "plant":
            for s in protocol.subjects:
                if s.id in subjects and has_path(s.plant, leaf.rest[1:]):
                    tail = ".".join(leaf.rest)
                    pf = protocol.plant_files.get(s.id)
                    there = f"its plant file {pf['path']} (or {protocol.path.name})" if pf else protocol.path.name
                    raise ConfigError(
                        f"{where}: subject {s.id} sets {tail} again in {there}, so sweeping '{path}' "
                        f"would not change it; sweep 'subjects.*.{tail}' (or scale it) instead."
                    )
        if (p.kind == "random" or p.start is not None or p.scale is not None) and not leaf.numeric:
            takes = "a string" if leaf.tp != "bool" else "true or false"
            raise ConfigError(f"{where}: '{path}' takes {takes}; list its values (values = [...]).")
        if p.scale is not None and leaf.tp != "float":
            raise ConfigError(f"{where}: '{path}' is an integer; scale only real-valued keys.")
        leaves.append(leaf)
    if len({t.path for t in leaves}) != len(leaves):
        raise ConfigError(f"{where}: scale lists a path twice.")
    bases: list[dict[str | None, float]] = []
    if p.scale is not None:
        for leaf in leaves:
            if leaf.per_subject:
                who = subjects if leaf.subject in (None, "*") else (str(leaf.subject),)
                base: dict[str | None, Any] = {sid: protocol_value(protocol, leaf, sid) for sid in who}
            else:
                base = {None: protocol_value(protocol, leaf, None)}
            missing = [k for k, v in base.items() if v is None]
            if missing:
                raise ConfigError(
                    f"{where}: '{leaf.path}' has no value in the protocol to scale; set it there, or sweep it by path."
                )
            bases.append({k: float(v) for k, v in base.items()})
    return ResolvedParameter(i, p, tuple(leaves), tuple(bases), subjects)


def _targets_overlap(a: Leaf, b: Leaf) -> bool:
    """Whether two targets set the same value for some subject (a subject's own key wins over
    the protocol-level plant value, so those overlap too)."""
    if a.per_subject != b.per_subject:
        return False
    if not a.per_subject:
        return a.path == b.path
    sa, sb = a.subject or "*", b.subject or "*"
    return a.rest == b.rest and (sa == "*" or sb == "*" or sa == sb)


@dataclass(frozen=True)
class LoadedSpec:
    """A validated sweep file with its protocol (see :func:`load_spec`)."""

    path: Path
    text: str
    spec: SweepSpec
    protocol_path: Path
    protocol_data: dict[str, Any]
    protocol_text: str
    #: the sweep's own overrides of every run (``mode``, ``cycles``)
    base_overrides: dict[str, Any]
    #: the protocol with ``base_overrides`` applied (the swept values at the protocol's)
    protocol: Protocol
    subjects: tuple[str, ...]
    seeds: tuple[int, ...]
    metrics: tuple[str, ...]
    parameters: tuple[ResolvedParameter, ...]
    #: ``--plant-params``: subject id -> path and sha256 of the plant file merged over its plant
    plant_files: dict[str, dict[str, str]] = dataclasses.field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.spec.name or self.path.stem

    def build_protocol(self, overrides: dict[str, Any]) -> Protocol:
        """The protocol of one point: the sweep's overrides, then the point's."""
        proto = protocol_from_table(
            self.protocol_data, self.protocol_text, self.protocol_path, {**self.base_overrides, **overrides}
        )
        return replace(proto, plant_files=self.plant_files) if self.plant_files else proto


def load_spec(path: str | Path, plant_params: Sequence[str] = ()) -> LoadedSpec:
    """Read and validate a sweep file and its protocol; every problem is one sentence naming
    the file and the key (:class:`~exo_cli.errors.ConfigError`, exit status 2).
    ``plant_params``: ``exo sweep --plant-params`` (:mod:`exo_cli.protocol.plant_files`),
    merged into the protocol's table before anything else."""
    from exo_cli.protocol.plant_files import load_plant_params, with_plant_files

    path = Path(path)
    data, text = read_toml(path, "sweep")
    spec = from_mapping(SweepSpec, data, source=str(path))
    source = str(path)
    protocol_path = Path(spec.protocol)
    if not protocol_path.is_absolute():
        protocol_path = path.parent / protocol_path
    if not protocol_path.is_file():
        raise ConfigError(f"{source}: protocol: no such protocol file {protocol_path}.")
    protocol_data, protocol_text = read_toml(protocol_path, "protocol")
    plant_files: dict[str, dict[str, str]] = {}
    if plant_params:
        ids = [str(s.get("id")) for s in protocol_data.get("subjects", []) if isinstance(s, dict)]
        applied = load_plant_params(plant_params, ids)
        protocol_data = with_plant_files(protocol_data, applied)
        plant_files = {sid: f.record() for sid, f in applied.items()}
    base: dict[str, Any] = {}
    if spec.mode is not None:
        base["controller.mode"] = spec.mode
    if spec.cycles is not None:
        base["timing.cycles"] = spec.cycles
    try:
        protocol = protocol_from_table(protocol_data, protocol_text, protocol_path, base)
    except ConfigError as err:
        if not plant_files:
            raise
        names = ", ".join(sorted({f["path"] for f in plant_files.values()}))
        raise ConfigError(f"{str(err).rstrip('.')} (with the plant file {names}).") from None
    protocol = replace(protocol, plant_files=plant_files)
    ids = [s.id for s in protocol.subjects]
    if spec.subjects == "all":
        subjects = tuple(ids)
    else:
        for sid in spec.subjects:
            if sid not in ids:
                raise ConfigError(
                    f"{source}: subjects: no subject '{sid}' in {protocol_path} (subjects: {', '.join(ids)})."
                )
        subjects = tuple(spec.subjects)
    resolved = [_resolve_parameter(i, p, protocol, subjects, source) for i, p in enumerate(spec.parameters)]
    fixed = {"controller.mode": "mode", "timing.cycles": "cycles"}
    for r in resolved:
        for leaf in r.targets:
            if leaf.path in fixed and leaf.path in base:
                raise ConfigError(
                    f"{source}: {r.where} sweeps '{leaf.path}', which the sweep's {fixed[leaf.path]} key also "
                    "sets; drop one."
                )
    for a in resolved:
        for b in resolved[: a.index]:
            for ta in a.targets:
                for tb in b.targets:
                    if _targets_overlap(ta, tb):
                        raise ConfigError(
                            f"{source}: {a.where} ('{ta.path}') and {b.where} ('{tb.path}') set the same value."
                        )
    return LoadedSpec(
        path=path,
        text=text,
        spec=spec,
        protocol_path=protocol_path,
        protocol_data=protocol_data,
        protocol_text=protocol_text,
        base_overrides=base,
        protocol=protocol,
        subjects=subjects,
        seeds=spec.seed_list,
        metrics=spec.metric_list,
        parameters=tuple(resolved),
        plant_files=plant_files,
    )


def metric_value(file_doc: dict[str, Any], name: str) -> Any:
    """A metric by its dotted name from a ``files[i]`` block of ``exo-analysis/1``; ``None``
    when the analysis gave none (no complete cycle, a single cycle's SD)."""
    node: Any = file_doc
    for key in name.split("."):
        if not isinstance(node, dict):
            return None
        node = node.get(key)
    if isinstance(node, float) and not math.isfinite(node):
        return None
    return node
