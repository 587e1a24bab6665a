"""Dotted-path overrides of a protocol's TOML table (``--set`` and sweeps).

``controller.pid.kp_rad_s_per_n = 3`` sets one key; ``plant.cable.mu`` sets the protocol-level
plant parameter (every subject's, unless a subject overrides it again); ``subjects.*.motion.
peak_angle_rad`` sets it for every subject and ``subjects.S2.plant.cable.mu`` for one subject.
The result is validated like any protocol file. A protocol-level plant key that every subject
sets again would change nothing: it is refused, naming the subjects' key to set instead.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import Any

from exo_cli.errors import ConfigError
from exo_cli.protocol.schema import Subject


def _set(table: dict[str, Any], keys: list[str], value: Any, where: str) -> None:
    node = table
    for key in keys[:-1]:
        nxt = node.get(key)
        if nxt is None:
            nxt = node[key] = {}
        if not isinstance(nxt, dict):
            raise ConfigError(f"{where}: '{key}' is not a table")
        node = nxt
    node[keys[-1]] = value


def has_path(table: Mapping[str, Any], keys: Sequence[str]) -> bool:
    """Whether the nested ``table`` holds the dotted path ``keys`` (a subject's own plant table
    that sets a protocol-level key again: here and in exo_cli.sweep.spec)."""
    node: Any = table
    for key in keys:
        if not isinstance(node, Mapping) or key not in node:
            return False
        node = node[key]
    return True


def _check_not_shadowed(out: Mapping[str, Any], keys: list[str], path: str, source: str) -> None:
    """A ``plant.`` key is every subject's unless a subject sets it again: one that every subject
    sets again (the bundled protocol's sheath bend, interface stiffness scale and IMU mounting, per
    subject) would be silently without effect, the trial or the sweep run as if it were not
    given."""
    subjects = [s for s in out.get("subjects", []) if isinstance(s, Mapping)]
    if keys[0] != "plant" or not subjects or not all(has_path(s, keys) for s in subjects):
        return
    ids = ", ".join(str(s.get("id", "?")) for s in subjects)
    raise ConfigError(
        f"{source}: '{path}' would change nothing: every subject ({ids}) sets its own; "
        f"set 'subjects.*.{path}' (or 'subjects.ID.{path}') instead."
    )


def apply_overrides(data: Mapping[str, Any], overrides: Mapping[str, Any], source: str = "override") -> dict[str, Any]:
    """A deep copy of ``data`` with every ``dotted.path = value`` applied."""
    out = copy.deepcopy(dict(data))
    for path, value in overrides.items():
        keys = path.split(".")
        if not all(keys):
            raise ConfigError(f"{source}: '{path}' is not a dotted key path")
        if keys[0] == "subjects":
            if len(keys) < 3:
                raise ConfigError(f"{source}: '{path}' needs subjects.ID.key or subjects.*.key")
            subjects = out.get("subjects", [])
            chosen = [s for s in subjects if keys[1] == "*" or s.get("id") == keys[1]]
            if not chosen:
                raise ConfigError(f"{source}: '{path}': no subject {keys[1]!r} in the protocol")
            for s in chosen:
                _set(s, keys[2:], value, f"{source}: {path}")
        else:
            _check_not_shadowed(out, keys, path, source)
            _set(out, keys, value, f"{source}: {path}")
    return out


def check_subjects_take(overrides: Mapping[str, Any], subjects: Sequence[Subject], option: str = "--set") -> None:
    """Refuse a protocol-level ``plant.`` override that one of ``subjects`` (those that will run)
    sets itself, in its own plant table or its plant file: for that subject it would change
    nothing (the sweep's rule, exo_cli.sweep.spec). :func:`apply_overrides` refuses only a key
    that every subject of the protocol sets again; this is for a command that knows its subjects."""
    for path in overrides:
        keys = path.split(".")
        if keys[0] != "plant" or len(keys) < 2:
            continue
        for s in subjects:
            if has_path(s.plant, keys[1:]):
                raise ConfigError(
                    f"{option} {path}: subject {s.id} sets {'.'.join(keys[1:])} itself (its own plant table or "
                    f"plant file), so it would not change for {s.id}; set 'subjects.*.{path}' "
                    f"(or 'subjects.{s.id}.{path}') instead."
                )


def parse_assignments(items: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` strings (``run-trial --set timing.rest_s=10``) as overrides; VALUE is read
    as a TOML value (``10``, ``0.5``, ``true``, ``"sine"``), else kept as a plain string."""
    import tomllib

    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"--set {item!r}: write KEY=VALUE, e.g. timing.rest_s=10")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        out[key] = value
    return out
