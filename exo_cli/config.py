"""Validated configuration dataclasses, loaded from TOML with one-sentence errors.

Every configurable value is a field of a frozen dataclass declared with :func:`param`, which
carries its unit, its allowed range and its source. :func:`from_mapping` builds a dataclass tree
from a TOML table and reports the first problem as one sentence naming the file and the dotted
key path (``stoop.toml: controller.pid.kp must be a number, not "high"``), as a
:class:`~exo_cli.errors.ConfigError` (exit status 2).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import operator
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from exo_cli.errors import ConfigError

T = TypeVar("T")


def param(
    default: Any,
    source: str = "",
    *,
    unit: str = "",
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    doc: str = "",
    spread: tuple[float, float] | None = None,
) -> Any:
    """A dataclass field with its unit, range and source (``[P]`` paper, ``[L]`` literature,
    ``[E]`` engineering estimate, ``[D]`` derived; see ``design/plant.md``). ``ge``/``gt``/
    ``le``/``lt`` bound what a file may set; ``spread`` is where the source puts the real value
    (design/plant.md's range), for what draws plants or holds a value with its uncertainty."""
    meta = {"source": source, "unit": unit, "ge": ge, "gt": gt, "le": le, "lt": lt, "doc": doc, "spread": spread}
    if isinstance(default, (list, dict, set)):
        return dataclasses.field(default_factory=lambda: default, metadata=meta)
    if dataclasses.is_dataclass(default) and not isinstance(default, type):
        return dataclasses.field(default_factory=lambda: default, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _fmt(value: Any) -> str:
    if isinstance(value, str):
        return f'"{value}"'
    return repr(value)


def _type_name(tp: Any) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, where: str, meta: Mapping[str, Any]) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(value, args[0], where, meta)
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            options = ", ".join(_fmt(c) for c in choices)
            raise ConfigError(f"{where} must be one of {options}, not {_fmt(value)}")
        return value
    if origin in (tuple, list):
        (item_tp, *_) = get_args(tp) or (Any,)
        if not isinstance(value, list):
            raise ConfigError(f"{where} must be a list, not {_fmt(value)}")
        items = [_convert(v, item_tp, f"{where}[{i}]", meta) for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where} must be a table, not {_fmt(value)}")
        return _build(typing.cast(type[Any], tp), value, where)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, not {_fmt(value)}")
        try:
            value = float(value)
        except OverflowError:  # a TOML integer of hundreds of digits
            raise ConfigError(f"{where} is a number too large for a float") from None
        if not math.isfinite(value):
            raise ConfigError(f"{where} must be a finite number, not {value}")
    elif tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, not {_fmt(value)}")
    elif tp is bool and not isinstance(value, bool):
        raise ConfigError(f"{where} must be true or false, not {_fmt(value)}")
    elif tp is str and not isinstance(value, str):
        raise ConfigError(f"{where} must be a string, not {_fmt(value)}")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        unit = f" {meta['unit']}" if meta.get("unit") not in (None, "", "1") else ""  # "1": dimensionless
        for key, ok, word in (
            ("ge", operator.ge, "at least"),
            ("gt", operator.gt, "greater than"),
            ("le", operator.le, "at most"),
            ("lt", operator.lt, "less than"),
        ):
            bound = meta.get(key)
            if bound is not None and not ok(value, bound):
                raise ConfigError(f"{where} must be {word} {bound:g}{unit}, not {value:g}")
    return value


@functools.cache
def _type_hints(cls: type[Any]) -> dict[str, Any]:
    """``get_type_hints`` of a dataclass, cached: it evaluates every string annotation on each
    call (two thirds of a protocol's validation time), and a class's hints never change."""
    return get_type_hints(cls)


def _build(cls: type[T], data: Mapping[str, Any], where: str) -> T:
    hints = _type_hints(cls)  # type: ignore[arg-type]
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    for key in data:
        if key not in fields:
            path = f"{where}.{key}" if where else key
            known = ", ".join(sorted(fields))
            raise ConfigError(f"{path} is not a known key (known here: {known})")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        path = f"{where}.{name}" if where else name
        if name in data:
            kwargs[name] = _convert(data[name], hints[name], path, f.metadata)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"{path} is missing")
    try:
        obj = cls(**kwargs)
    except ConfigError as err:
        prefix = f"{where}: " if where and not str(err).startswith(where) else ""
        raise ConfigError(f"{prefix}{err}") from None
    return obj


def from_mapping(cls: type[T], data: Mapping[str, Any], *, source: str, where: str = "") -> T:
    """Build ``cls`` from a TOML table; errors name ``source`` and the key path."""
    try:
        return _build(cls, data, where)
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}.".replace("..", ".")) from None


def read_toml(path: str | Path, what: str) -> tuple[dict[str, Any], str]:
    """Read a TOML file, returning its table and its text; one sentence for any problem."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{path}: no such {what} file.")
    if path.is_dir():
        raise ConfigError(f"{path}: is a folder, not a {what} file.")
    from exo_cli.untrusted import MAX_TOML_BYTES, read_text_file

    text = read_text_file(path, MAX_TOML_BYTES, f"{what} file", ConfigError)
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML ({err}).") from None
    except RecursionError:  # tomllib parses nested arrays and inline tables recursively
        raise ConfigError(f"{path}: nested too deeply to be a {what} file.") from None


def to_dict(obj: Any) -> Any:
    """A dataclass tree as plain JSON-ready values."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    return obj


def merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge two TOML tables (``override`` wins)."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def sources(cls: type[Any], prefix: str = "") -> dict[str, dict[str, Any]]:
    """Every parameter of a dataclass tree with its default, unit and source (for reports)."""
    out: dict[str, dict[str, Any]] = {}
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        path = f"{prefix}{f.name}"
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            out.update(sources(tp, path + "."))  # type: ignore[arg-type]
        else:
            default = f.default if f.default is not dataclasses.MISSING else None
            out[path] = {"default": default, **dict(f.metadata)}
    return out
