"""The import map (``exo import SOURCE --map MAP.toml``): which variables or columns of a source
recording become which ``/signals`` datasets, in what unit, on what time base, with which root
attributes, and how the cycles are found when the source has none.

Every key is checked (:func:`exo_cli.config.from_mapping`): a problem is one sentence naming the
map file and the key. Units come from a small table per dimension (:data:`UNITS`); a unit not in
it is refused rather than guessed. A transducer unit (volts, counts) needs a calibration
``gain`` (SI units per source unit) and ``offset`` (the source's reading at zero).
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from exo_cli.config import from_mapping, param, read_toml
from exo_cli.errors import ConfigError
from exo_cli.trial.schema import SIGNALS

#: known units per SI unit of a ``/signals`` dataset: SI value = factor * source value
UNITS: dict[str, dict[str, float]] = {
    "s": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "min": 60.0},
    "rad": {"rad": 1.0, "deg": math.pi / 180.0, "mrad": 1e-3, "rev": 2.0 * math.pi},
    "rad/s": {"rad/s": 1.0, "deg/s": math.pi / 180.0, "rpm": 2.0 * math.pi / 60.0, "rev/s": 2.0 * math.pi},
    "rad/s^2": {"rad/s^2": 1.0, "deg/s^2": math.pi / 180.0},
    "N": {"N": 1.0, "kN": 1e3, "kgf": 9.80665, "lbf": 4.4482216152605},  # kgf, lbf: NIST SP 811
    "A": {"A": 1.0, "mA": 1e-3},
    "1": {"1": 1.0},
}
#: transducer outputs: SI value = gain * factor * (source value - offset), gain required
TRANSDUCER_UNITS: dict[str, float] = {"V": 1.0, "mV": 1e-3, "counts": 1.0}

#: the SI unit of each ``/signals`` dataset (trial-format.md)
TARGET_UNIT: dict[str, str] = {c.name: c.unit for c in SIGNALS}
#: datasets the analysis needs (design/metrics.md): a map must give them (cycle: or [cycles])
NEEDED = ("trunk_angle", "force_ref", "force", "motor_current")
#: integer datasets: taken as they are (no unit conversion, held between samples when resampling)
INTEGER_SIGNALS = ("cycle", "phase", "drive_mode")


def _required(doc: str = "", *, unit: str = "", ge: float | None = None, le: float | None = None) -> Any:
    """A map key without a default (checked like :func:`exo_cli.config.param`'s)."""
    meta = {"source": "", "unit": unit, "ge": ge, "gt": None, "le": le, "lt": None, "doc": doc}
    return dataclasses.field(metadata=meta)


_SUBJECT_CODE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,31}$")


@dataclass(frozen=True)
class SourceMap:
    """How to read the source file."""

    format: Literal["auto", "csv", "mat"] = param("auto", doc="auto: from the file extension (.csv, .mat)")
    delimiter: str = param(",", doc="CSV field separator")
    comment: str = param("", doc="CSV: lines starting with this are skipped (e.g. '#')")
    units_row: bool = param(False, doc="CSV: the row after the header holds units (exo export writes one)")


@dataclass(frozen=True)
class TimeMap:
    """The source's time stamps and the nominal rate of the trial file."""

    column: str = _required(doc="CSV column or MAT variable of the time stamps")
    unit: str = param("s")
    index: int | None = param(None, ge=1, doc="MAT: row/column of a 2-D variable (1-based, as MATLAB)")
    rate_hz: float | None = param(None, gt=0.0, le=1e6, unit="Hz", doc="nominal rate; default 1/median step")
    uniform_tolerance: float = param(
        1e-4, ge=0.0, lt=0.5, doc="steps within this fraction of a tick are uniform (no resampling)"
    )
    max_step_ticks: float = param(1.5, gt=1.0, le=10.0, doc="a step longer than this many ticks is a gap: refused")
    max_nan_run: int = param(0, ge=0, doc="NaN runs up to this many samples are filled linearly; longer: refused")


@dataclass(frozen=True)
class AttrsMap:
    """Root attributes of the trial file (trial-format.md)."""

    subject: str = _required(doc="subject code, never a name")
    load_kg: float = _required(ge=0.0, le=100.0, unit="kg")
    control_mode: Literal["closed-loop", "open-loop"] = _required()
    plant: Literal["rig", "sim"] = param("rig")
    created_utc: str = param("", doc="ISO 8601 start time; default the source file's modification time")
    description: str = param("", doc="free text kept in the file (no names of people)")
    status: Literal["complete", "aborted"] = param(
        "complete", doc="aborted: the recording stopped early; a cycle counts only if the recording moved past it"
    )
    abort_reason: str = param("", doc="why it stopped (with status = aborted)")


@dataclass(frozen=True)
class ControllerMap:
    """The recording's impedance law (paper eq. 14), for the analysis's slope deviation."""

    stiffness_n: float | None = param(None, "[P] eq. (14)", unit="N", gt=0.0)
    damping_ns: float | None = param(None, "[P] eq. (14)", unit="N s", ge=0.0)


@dataclass(frozen=True)
class SignalMap:
    """One ``/signals`` dataset from one source column: SI = gain * factor(unit) * (raw - offset)."""

    column: str = _required(doc="CSV column or MAT variable (a dotted path into structs: signals.force)")
    unit: str = _required(doc="the source's unit: one of UNITS for the dataset, or V, mV, counts with a gain")
    gain: float | None = param(None, doc="SI units per source unit (N/V for a load cell); default 1")
    offset: float = param(0.0, doc="the source's reading at zero, in the source unit")
    index: int | None = param(None, ge=1, doc="MAT: row/column of a 2-D variable (1-based, as MATLAB)")


@dataclass(frozen=True)
class CyclesMap:
    """Cycles from the trunk angle, when the source has no cycle column: a cycle is an excursion
    above ``high_rad`` (hysteresis: it ends only below ``low_rad``), from the last sample at or
    below ``low_rad`` before it to the first one after it; flexion up to the peak, extension after."""

    high_rad: float = param(0.5, gt=0.0, le=math.pi, unit="rad")
    low_rad: float = param(0.15, ge=-math.pi, lt=math.pi, unit="rad")
    min_duration_s: float = param(1.0, gt=0.0, unit="s", doc="shorter excursions are not cycles")


@dataclass(frozen=True)
class ImportMap:
    """A whole map file (see the module docstring and data/daq_example_map.toml)."""

    time: TimeMap
    attrs: AttrsMap
    source: SourceMap = field(default_factory=SourceMap)
    controller: ControllerMap = field(default_factory=ControllerMap)
    cycles: CyclesMap | None = None
    signals: dict[str, SignalMap] = field(default_factory=dict)
    path: Path = Path("map.toml")
    text: str = ""


def unit_factor(dataset: str, unit: str, gain: float | None) -> tuple[float, str]:
    """``(factor, how)`` converting ``unit`` to ``dataset``'s SI unit (gain folded in); raises
    ValueError with the reason for an unknown unit or a transducer unit without a gain."""
    target = TARGET_UNIT[dataset]
    table = UNITS[target]
    if unit in table:
        factor = table[unit] * (1.0 if gain is None else gain)
        return factor, f"{target} = {factor:.12g} * ({unit} - offset)"
    if unit in TRANSDUCER_UNITS:
        if gain is None:
            raise ValueError(f"unit '{unit}' needs a calibration gain ({target} per {unit})")
        factor = TRANSDUCER_UNITS[unit] * gain
        return factor, f"{target} = {factor:.12g} * ({unit} - offset)"
    known = ", ".join([*table, *(u + " (with gain)" for u in TRANSDUCER_UNITS)])
    raise ValueError(f"unknown unit '{unit}' for {target} (known: {known})")


def parse_map(data: dict[str, Any], path: Path, text: str = "") -> ImportMap:
    """Validate a map's TOML table; one sentence naming ``path`` and the key for any problem."""
    src = str(path)
    known = {"source", "time", "attrs", "controller", "cycles", "signals"}
    for key in data:
        if key not in known:
            raise ConfigError(f"{src}: {key} is not a known key (known here: {', '.join(sorted(known))}).")
    for key in ("time", "attrs"):
        if key not in data:
            raise ConfigError(f"{src}: [{key}] is missing.")
    tables: dict[str, Any] = {}
    for key, cls in (
        ("source", SourceMap),
        ("time", TimeMap),
        ("attrs", AttrsMap),
        ("controller", ControllerMap),
        ("cycles", CyclesMap),
    ):
        if key in data:
            if not isinstance(data[key], dict):
                raise ConfigError(f"{src}: {key} must be a table.")
            tables[key] = from_mapping(cls, data[key], source=src, where=key)
    raw_signals = data.get("signals", {})
    if not isinstance(raw_signals, dict):
        raise ConfigError(f"{src}: signals must be a table of [signals.NAME] tables.")
    signals: dict[str, SignalMap] = {}
    for name, table in raw_signals.items():
        where = f"signals.{name}"
        if name == "time":
            raise ConfigError(f"{src}: {where}: the time stamps are mapped in [time], not [signals.time].")
        if name not in TARGET_UNIT:
            names = ", ".join(n for n in TARGET_UNIT if n != "time")
            raise ConfigError(f"{src}: {where} is not a /signals dataset (known: {names}).")
        if not isinstance(table, dict):
            raise ConfigError(f"{src}: {where} must be a table (column, unit, ...).")
        sig = from_mapping(SignalMap, table, source=src, where=where)
        if name in INTEGER_SIGNALS:
            if sig.unit != "1" or sig.gain is not None or sig.offset != 0.0:
                raise ConfigError(f'{src}: {where}.unit must be "1" with no gain or offset (an integer index).')
        else:
            try:
                unit_factor(name, sig.unit, sig.gain)
            except ValueError as err:
                raise ConfigError(f"{src}: {where}.unit: {err}.") from None
        signals[name] = sig
    tm: TimeMap = tables["time"]
    if tm.unit not in UNITS["s"]:
        raise ConfigError(f"{src}: time.unit: unknown unit '{tm.unit}' for s (known: {', '.join(UNITS['s'])}).")
    attrs: AttrsMap = tables["attrs"]
    if not _SUBJECT_CODE.match(attrs.subject):
        raise ConfigError(
            f"{src}: attrs.subject must be a subject code (letters, digits, '.', '_', '-', up to 32, no spaces), "
            f'not "{attrs.subject}".'
        )
    if attrs.created_utc:
        from datetime import datetime

        try:
            datetime.fromisoformat(attrs.created_utc.replace("Z", "+00:00"))
        except ValueError:
            raise ConfigError(
                f'{src}: attrs.created_utc must be an ISO 8601 time, not "{attrs.created_utc}".'
            ) from None
    for name in NEEDED:
        if name not in signals:
            raise ConfigError(f"{src}: [signals.{name}] is missing (exo analyze needs it).")
    cycles: CyclesMap | None = tables.get("cycles")
    if "cycle" not in signals and cycles is None:
        raise ConfigError(f"{src}: the map gives neither [signals.cycle] nor [cycles] (how to find the cycles).")
    if "phase" in signals and "cycle" not in signals:
        raise ConfigError(f"{src}: signals.phase is mapped without signals.cycle.")
    if cycles is not None and cycles.low_rad >= cycles.high_rad:
        raise ConfigError(f"{src}: cycles.low_rad ({cycles.low_rad:g}) must be below cycles.high_rad.")
    return ImportMap(
        time=tm,
        attrs=attrs,
        source=tables.get("source", SourceMap()),
        controller=tables.get("controller", ControllerMap()),
        cycles=cycles,
        signals=signals,
        path=path,
        text=text,
    )


def load_map(path: str | Path) -> ImportMap:
    """Read and validate a map file."""
    path = Path(path)
    data, text = read_toml(path, "map")
    return parse_map(data, path, text)
