"""The ``exo-plant/1`` file (``design/digital-twin.md``): an identified plant, in TOML.

Its ``[plant]`` table has exactly the keys, units and meaning of a protocol's ``[plant]`` table
(the dotted paths of :mod:`exo_cli.plant.sim.params`) and goes through the same validation
(:func:`exo_cli.plant.sim.params.resolve_sim_params`), so it can be used wherever that table is.
``[identification]`` says how each value was found (estimate, 95 % interval, method, or
``"nominal"`` when the recordings cannot tell it), the lumped quantities the data can tell with
the split that was assumed, and the fit on the cycles not used. A file is untrusted input: every
problem is one sentence naming the file and the key (:class:`~exo_cli.errors.ConfigError`).
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from exo_cli.config import read_toml, sources
from exo_cli.errors import ConfigError, OutputExistsError
from exo_cli.plant.sim.params import SimParams, resolve_sim_params

SCHEMA = "exo-plant/1"
NOMINAL = "nominal"
#: signals the fit is reported for (``design/digital-twin.md``, "Fit")
FIT_SIGNALS = ("motor_current", "motor_velocity", "tracking_error", "force")
_TOP_KEYS = ("schema", "software_version", "created_utc", "sources", "plant", "identification")
_ID_KEYS = ("parameters", "lumped", "fit", "notes")
_PARAM_KEYS = ("estimate", "ci95_low", "ci95_high", "method", "assumed")
_LUMPED_KEYS = ("estimate", "ci95_low", "ci95_high", "unit", "method", "meaning", "assumed")
_FIT_KEYS = ("cycles", "twin", "nominal")
_SOURCE_KEYS = ("path", "sha256", "cycles_used")


@dataclass(frozen=True)
class Estimate:
    """How one value was found: the estimate, its 95 % interval (None when ``method`` is
    ``"nominal"`` or a fixed assumption) and, for a split of a lumped quantity, what was assumed."""

    estimate: float
    ci95_low: float | None = None
    ci95_high: float | None = None
    method: str = NOMINAL
    assumed: str = ""

    @property
    def identified(self) -> bool:
        return self.method != NOMINAL and self.ci95_low is not None and self.ci95_high is not None

    def contains(self, value: float) -> bool:
        """True when ``value`` lies inside the 95 % interval."""
        return self.identified and float(self.ci95_low) <= value <= float(self.ci95_high)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Lumped(Estimate):
    """A quantity the data can tell although its parts cannot be told apart (``mu Theta`` and the
    gear efficiencies act together on current against force), with its unit and meaning."""

    unit: str = ""
    meaning: str = ""


@dataclass(frozen=True)
class Fit:
    """The fit % per signal on the held-out cycles, with the twin and with the nominal plant."""

    cycles: tuple[int, ...] = ()
    twin: dict[str, float] = field(default_factory=dict)
    nominal: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Source:
    """A trial file the plant was identified from, and which of its cycles were used."""

    path: str
    sha256: str
    cycles_used: tuple[int, ...]


@dataclass(frozen=True)
class PlantFile:
    """An identified plant (``exo-plant/1``)."""

    #: the nested ``[plant]`` table (a protocol's keys, units and meaning)
    plant: dict[str, Any]
    #: per parameter (dotted path of ``exo_cli.plant.sim.params``): how it was found
    parameters: dict[str, Estimate] = field(default_factory=dict)
    lumped: dict[str, Lumped] = field(default_factory=dict)
    fit: Fit = field(default_factory=Fit)
    sources: tuple[Source, ...] = ()
    software_version: str = ""
    created_utc: str = ""
    notes: str = ""

    def sim_params(self, source: str = "plant file") -> SimParams:
        """The plant as validated simulation parameters (defaults where the table is silent)."""
        return resolve_sim_params(self.plant, {}, source=source, where="plant")

    def identifiable(self) -> dict[str, Estimate]:
        """The parameters reported with an interval (not ``"nominal"``)."""
        return {k: v for k, v in self.parameters.items() if v.identified}


# --- the [plant] table ------------------------------------------------------------------------
def known_plant_keys() -> dict[str, dict[str, Any]]:
    """Every dotted key a ``[plant]`` table may hold, with its default, unit and range."""
    return sources(SimParams)


def flatten(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"cable": {"mu": 0.1}}`` -> ``{"cable.mu": 0.1}``."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, path + "."))
        else:
            out[path] = value
    return out


def nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    """``{"cable.mu": 0.1}`` -> ``{"cable": {"mu": 0.1}}``."""
    out: dict[str, Any] = {}
    for path, value in flat.items():
        node = out
        *parents, leaf = path.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return out


# --- reading ----------------------------------------------------------------------------------
def _where(path: Path, key: str) -> str:
    return f"{path}: {key}"


def _number(path: Path, key: str, value: Any, *, optional: bool = False) -> float | None:
    if value is None and optional:
        return None
    try:  # a TOML integer can be too large for a float (OverflowError)
        finite = not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(float(value))
    except OverflowError:
        finite = False
    if not finite:
        shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:40] + "..."
        raise ConfigError(f"{_where(path, key)} must be a finite number, not {shown}.")
    return float(value)


def _string(path: Path, key: str, value: Any) -> str:
    if not isinstance(value, str):
        raise ConfigError(f"{_where(path, key)} must be a string, not {value!r}.")
    return value


def _table(path: Path, key: str, value: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{_where(path, key)} must be a table, not {value!r}.")
    return value


def _only(path: Path, key: str, table: Mapping[str, Any], allowed: Sequence[str]) -> None:
    for k in table:
        if k not in allowed:
            where = f"{key}.{k}" if key else k
            raise ConfigError(f"{path}: {where} is not a known key (known here: {', '.join(allowed)}).")


def _cycles(path: Path, key: str, value: Any) -> tuple[int, ...]:
    if not isinstance(value, list) or not all(isinstance(c, int) and not isinstance(c, bool) for c in value):
        raise ConfigError(f"{_where(path, key)} must be a list of cycle numbers, not {value!r}.")
    if any(c < 0 for c in value):
        raise ConfigError(f"{_where(path, key)} must hold cycle numbers of 0 or more, not {value!r}.")
    return tuple(value)


def _estimate(path: Path, key: str, raw: Any, cls: type[Estimate], allowed: Sequence[str]) -> Any:
    table = _table(path, key, raw)
    _only(path, key, table, allowed)
    if "estimate" not in table:
        raise ConfigError(f"{_where(path, key)}.estimate is missing.")
    est = _number(path, f"{key}.estimate", table["estimate"])
    lo = _number(path, f"{key}.ci95_low", table.get("ci95_low"), optional=True)
    hi = _number(path, f"{key}.ci95_high", table.get("ci95_high"), optional=True)
    if (lo is None) != (hi is None):
        raise ConfigError(f"{_where(path, key)} must give both ci95_low and ci95_high, or neither.")
    if lo is not None and hi is not None and lo > hi:
        raise ConfigError(f"{_where(path, key)}.ci95_low ({lo:g}) must not exceed ci95_high ({hi:g}).")
    kwargs: dict[str, Any] = {"estimate": est, "ci95_low": lo, "ci95_high": hi}
    for text_key in ("method", "assumed", "unit", "meaning"):
        if text_key in table:
            kwargs[text_key] = _string(path, f"{key}.{text_key}", table[text_key])
    return cls(**kwargs)


def plant_file_from_table(data: Mapping[str, Any], path: Path) -> PlantFile:
    """Validate a parsed ``exo-plant/1`` table; one sentence naming ``path`` and the key."""
    _only(path, "", data, _TOP_KEYS)
    schema = data.get("schema")
    if schema != SCHEMA:
        raise ConfigError(f"{path}: schema must be {SCHEMA!r}, not {schema!r} (is it a plant file?).")
    if "plant" not in data:
        raise ConfigError(f"{path}: the [plant] table is missing.")
    plant = dict(_table(path, "plant", data["plant"]))
    # the same validation as a protocol's [plant] table: unknown keys, types and ranges
    resolve_sim_params(plant, {}, source=str(path), where="plant")
    known = known_plant_keys()
    ident = _table(path, "identification", data.get("identification", {}))
    _only(path, "identification", ident, _ID_KEYS)
    params: dict[str, Estimate] = {}
    for key, raw in _table(path, "identification.parameters", ident.get("parameters", {})).items():
        where = f'identification.parameters."{key}"'
        if key not in known:
            raise ConfigError(f"{path}: {where} is not a parameter of the plant (a [plant] key such as cable.mu).")
        params[key] = _estimate(path, where, raw, Estimate, _PARAM_KEYS)
    lumped: dict[str, Lumped] = {}
    for key, raw in _table(path, "identification.lumped", ident.get("lumped", {})).items():
        lumped[key] = _estimate(path, f"identification.lumped.{key}", raw, Lumped, _LUMPED_KEYS)
    fit_raw = _table(path, "identification.fit", ident.get("fit", {}))
    _only(path, "identification.fit", fit_raw, _FIT_KEYS)
    fit_parts: dict[str, dict[str, float]] = {}
    for which in ("twin", "nominal"):
        t = _table(path, f"identification.fit.{which}", fit_raw.get(which, {}))
        _only(path, f"identification.fit.{which}", t, FIT_SIGNALS)
        fit_parts[which] = {
            k: float(_number(path, f"identification.fit.{which}.{k}", v))  # type: ignore[arg-type]
            for k, v in t.items()
        }
    fit = Fit(
        cycles=_cycles(path, "identification.fit.cycles", fit_raw.get("cycles", [])),
        twin=fit_parts["twin"],
        nominal=fit_parts["nominal"],
    )
    srcs: list[Source] = []
    raw_sources = data.get("sources", [])
    if not isinstance(raw_sources, list):
        raise ConfigError(f"{path}: sources must be a list of tables, not {raw_sources!r}.")
    for i, raw in enumerate(raw_sources):
        key = f"sources[{i}]"
        t = _table(path, key, raw)
        _only(path, key, t, _SOURCE_KEYS)
        for need in _SOURCE_KEYS:
            if need not in t:
                raise ConfigError(f"{path}: {key}.{need} is missing.")
        sha = _string(path, f"{key}.sha256", t["sha256"])
        if not re.fullmatch(r"[0-9a-f]{64}", sha):
            raise ConfigError(f"{path}: {key}.sha256 must be 64 lowercase hex digits, not {sha!r}.")
        srcs.append(
            Source(_string(path, f"{key}.path", t["path"]), sha, _cycles(path, f"{key}.cycles_used", t["cycles_used"]))
        )
    notes = _string(path, "identification.notes", ident.get("notes", ""))
    return PlantFile(
        plant=plant,
        parameters=params,
        lumped=lumped,
        fit=fit,
        sources=tuple(srcs),
        software_version=_string(path, "software_version", data.get("software_version", "")),
        created_utc=_string(path, "created_utc", data.get("created_utc", "")),
        notes=notes,
    )


def load_plant_file(path: str | Path) -> PlantFile:
    """Read and validate an ``exo-plant/1`` file (ConfigError, one sentence, on any problem:
    read_toml bounds its size and its nesting)."""
    path = Path(path)
    data, _ = read_toml(path, "plant")
    return plant_file_from_table(data, path)


# --- writing ----------------------------------------------------------------------------------
_BARE = re.compile(r"[A-Za-z0-9_-]+")


def _key(k: str) -> str:
    return k if _BARE.fullmatch(k) else _str(k)


def _str(s: str) -> str:
    out = s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n").replace("\t", "\\t")
    return f'"{out}"'


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"a plant file holds finite numbers only, not {v}")
        return repr(v)
    if isinstance(v, str):
        return _str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _emit_table(lines: list[str], header: str, table: Mapping[str, Any]) -> None:
    scalars = {k: v for k, v in table.items() if not isinstance(v, Mapping)}
    subs = {k: v for k, v in table.items() if isinstance(v, Mapping)}
    if scalars or not subs:
        lines.append(f"\n[{header}]")
        lines.extend(f"{_key(k)} = {_value(v)}" for k, v in scalars.items())
    for k, v in subs.items():
        _emit_table(lines, f"{header}.{_key(k)}", v)


def _estimate_table(e: Estimate) -> dict[str, Any]:
    out: dict[str, Any] = {"estimate": float(e.estimate)}
    if e.ci95_low is not None and e.ci95_high is not None:
        out["ci95_low"] = float(e.ci95_low)
        out["ci95_high"] = float(e.ci95_high)
    out["method"] = e.method
    if e.assumed:
        out["assumed"] = e.assumed
    if isinstance(e, Lumped):
        if e.unit:
            out["unit"] = e.unit
        if e.meaning:
            out["meaning"] = e.meaning
    return out


def plant_file_text(pf: PlantFile) -> str:
    """The TOML text of a plant file."""
    lines = [
        f"schema = {_str(SCHEMA)}",
        f"software_version = {_str(pf.software_version)}",
        f"created_utc = {_str(pf.created_utc)}",
        "sources = ["
        + ", ".join(
            _value({"path": s.path, "sha256": s.sha256, "cycles_used": list(s.cycles_used)}) for s in pf.sources
        )
        + "]",
    ]
    _emit_table(lines, "plant", pf.plant)
    ident: dict[str, Any] = {}
    if pf.notes:
        ident["notes"] = pf.notes
    ident["fit"] = {"cycles": list(pf.fit.cycles), "twin": dict(pf.fit.twin), "nominal": dict(pf.fit.nominal)}
    ident["parameters"] = {k: _estimate_table(v) for k, v in pf.parameters.items()}
    ident["lumped"] = {k: _estimate_table(v) for k, v in pf.lumped.items()}
    lines.append("\n[identification]")
    if pf.notes:
        lines.append(f"notes = {_value(pf.notes)}")
    _emit_table(lines, "identification.fit", ident["fit"])
    for k, v in ident["parameters"].items():
        _emit_table(lines, f"identification.parameters.{_key(k)}", v)
    for k, v in ident["lumped"].items():
        _emit_table(lines, f"identification.lumped.{_key(k)}", v)
    return "\n".join(lines) + "\n"


def write_plant_file(path: str | Path, pf: PlantFile, *, overwrite: bool = False) -> Path:
    """Write ``pf`` to ``path`` (validated as it would be read back); never replaces an existing
    file unless ``overwrite``. The file appears whole or not at all (written aside, then renamed)."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise OutputExistsError(f"{path}: exists; not overwritten (pass --force to replace it).")
    text = plant_file_text(pf)
    import tomllib

    plant_file_from_table(tomllib.loads(text), path)  # what is written reads back
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        tmp.write_text(text, encoding="utf-8")
        if not overwrite and path.exists():
            raise OutputExistsError(f"{path}: exists; not overwritten (pass --force to replace it).")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
