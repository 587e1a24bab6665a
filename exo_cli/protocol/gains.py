"""A copy of a protocol's text with new values in some of its tables: the PID gains of
``[controller.pid]`` (``exo tune --out``), and the load-cell cross-check's bounds of ``[safety]``
a twin supports (``exo_cli.twin.cross_check``).

The text is edited line by line (comments, order and every other value kept as written), then
parsed back and compared with the original table: anything but the given values differing, or a
value not found where it can be edited (an inline table, dotted keys elsewhere), is one sentence
naming the file (:class:`~exo_cli.errors.ConfigError`).
"""

from __future__ import annotations

import os
import re
import tempfile
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from exo_cli.errors import ConfigError, OutputExistsError

if TYPE_CHECKING:
    from exo_cli.protocol.load import Protocol

GAIN_KEYS = ("kp_rad_s_per_n", "ki_rad_s2_per_n", "kd_rad_per_n")
#: the [safety] keys a twin may narrow (exo_cli.twin.cross_check)
CROSS_CHECK_KEYS = (
    "force_current_gain_max",
    "force_current_gain_min",
    "force_current_ratio_min",
    "force_current_ratio_max",
)

_HEADER = re.compile(r"^\s*\[\s*([^\[\]]+?)\s*\]\s*(#.*)?$")
_ARRAY_HEADER = re.compile(r"^\s*\[\[")


def _assignment(key: str) -> re.Pattern[str]:
    """``key = value  # comment`` (bare key, a number as the value)."""
    return re.compile(rf"^(\s*{re.escape(key)}\s*=\s*)([-+0-9.eE_]+|inf|nan)(\s*(#.*)?)$")


def _fmt(value: float) -> str:
    return f"{value:.4g}" if value != 0 else "0.0"


def set_pid_gains(text: str, gains: Mapping[str, float], *, source: str, note: str = "") -> str:
    """``text`` with each of ``gains`` (keys of :data:`GAIN_KEYS`) set in its ``[controller.pid]``
    table (:func:`set_table_values`)."""
    return set_table_values(text, "controller.pid", gains, allowed=GAIN_KEYS, source=source, note=note)


def set_table_values(
    text: str, table: str, values: Mapping[str, float], *, allowed: Sequence[str], source: str, note: str = ""
) -> str:
    """``text`` with each of ``values`` (keys of ``allowed``) set in its ``[table]`` table:
    replaced where the key is written, added under the table's header where it is not, the
    table appended at the end where there is none; ``note`` (one line) as a comment under the
    header. Checked by parsing the result back."""
    unknown = [k for k in values if k not in allowed]
    if unknown:
        raise ValueError(f"not a key of [{table}] that can be set here: {unknown[0]}")
    lines = text.splitlines(keepends=True)
    current: str | None = None
    header_line: int | None = None
    done: set[str] = set()
    for i, line in enumerate(lines):
        body = line.rstrip("\r\n")
        if _ARRAY_HEADER.match(body):
            current = "[[array]]"
            continue
        head = _HEADER.match(body)
        if head:
            current = re.sub(r"\s*\.\s*", ".", head.group(1))
            if current == table:
                header_line = i
            continue
        if current != table:
            continue
        for key, value in values.items():
            m = _assignment(key).match(body)
            if m:
                end = line[len(body) :]
                lines[i] = f"{m.group(1)}{_fmt(value)}{m.group(3)}{end}"
                done.add(key)
    if header_line is None and _has_table(text, table):
        raise ConfigError(
            f"{source}: {table} is not written as its own [{table}] table (an inline table or "
            "dotted keys); set the values by hand."
        )
    missing = [k for k in values if k not in done]
    comment = f"# {' '.join(note.split())}\n" if note else ""
    added = comment + "".join(f"{k} = {_fmt(values[k])}\n" for k in missing)
    if header_line is not None:
        lines.insert(header_line + 1, added)
    elif added:
        tail = "" if not lines or lines[-1].endswith("\n") else "\n"
        lines.append(f"{tail}\n[{table}]\n{added}")
    out = "".join(lines)
    _check(text, out, table, values, source)
    return out


def _has_table(text: str, table: str) -> bool:
    try:
        node: Any = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return False  # the check after the edit reports it
    for part in table.split("."):
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return True


def _check(before: str, after: str, table: str, values: Mapping[str, float], source: str) -> None:
    try:
        old = tomllib.loads(before)
        new = tomllib.loads(after)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(
            f"{source}: the protocol with the new values is not valid TOML ({err}); set them by hand."
        ) from None
    expected: dict[str, Any] = _copy(old)
    node: Any = expected
    for part in table.split("."):
        node = node.setdefault(part, {}) if isinstance(node, dict) else None
        if not isinstance(node, dict):
            raise ConfigError(f"{source}: {table} is not a table; set the values by hand.")
    for k, v in values.items():
        node[k] = float(f"{_fmt(v)}")
    if new != expected:
        raise ConfigError(
            f"{source}: the values could not be changed alone (is [{table}] written as an inline table or "
            "with dotted keys?); set them by hand."
        )


def _copy(table: Any) -> Any:
    if isinstance(table, dict):
        return {k: _copy(v) for k, v in table.items()}
    if isinstance(table, list):
        return [_copy(v) for v in table]
    return table


def write_protocol_with_gains(
    protocol: Protocol,
    gains: Mapping[str, float],
    out: Path,
    *,
    force: bool,
    note: str = "",
    safety: Mapping[str, float] | None = None,
    safety_note: str = "",
) -> Path:
    """Write :func:`set_pid_gains` of ``protocol``'s text, and ``safety``'s cross-check bounds
    (keys of :data:`CROSS_CHECK_KEYS`) set in its ``[safety]``, to ``out`` (through a temporary
    file, loaded back as a protocol before it takes the name); never over an existing file without
    ``force``, never over the protocol itself."""
    from exo_cli.protocol.load import load_protocol

    if out.exists() and out.resolve() == protocol.path.resolve():
        raise ConfigError(f"{out}: --out names the protocol itself; write the tuned copy to another file.")
    if out.exists() and not force:
        raise OutputExistsError(f"{out}: the file exists; use --force to overwrite it.")
    text = set_pid_gains(protocol.text, gains, source=str(protocol.path), note=note)
    if safety:
        text = set_table_values(
            text, "safety", safety, allowed=CROSS_CHECK_KEYS, source=str(protocol.path), note=safety_note
        )
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".toml", dir=out.parent)
    except OSError as err:
        raise ConfigError(f"{out}: cannot write there ({err.strerror}).") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        load_protocol(tmp)  # the copy must load as a protocol
        os.chmod(tmp, 0o644)
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out
