"""The reference pages, generated from the code at every build (``docs/hooks/reference.py``):
every command and option from the typer app's click tree, every key of the protocol, rig and
plant files from their schema dataclasses (unit, default, range, source), and the trial file's
datasets from :mod:`exo_cli.trial.schema`. Pure functions returning Markdown, so that the tests
(tests/docs/) can check them without MkDocs."""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from collections.abc import Iterator
from typing import Any, Literal, get_args, get_origin, get_type_hints

GENERATED = "<!-- generated at build time by docs/hooks/refgen.py: do not edit -->\n\n"


# --- commands ---------------------------------------------------------------------------------
# typer may carry its own copy of click (typer._click): the tree is read by duck typing, not by
# isinstance against the click package
Command = Any


def _is_group(cmd: Command) -> bool:
    return hasattr(cmd, "list_commands")


def _is_option(p: Any) -> bool:
    return hasattr(p, "opts") and getattr(p, "param_type_name", "") == "option"


def _is_argument(p: Any) -> bool:
    return getattr(p, "param_type_name", "") == "argument"


def _ctx(cmd: Command, name: str) -> Any:
    return cmd.context_class(cmd, info_name=name)


def cli_command() -> Command:
    """The ``exo`` command as click sees it, every command registered."""
    import typer

    from exo_cli.cli.main import app

    return typer.main.get_command(app)


def walk(cmd: Command, path: tuple[str, ...] = ("exo",)) -> Iterator[tuple[tuple[str, ...], Command]]:
    """Every command of the tree, depth first, with its full name."""
    yield path, cmd
    if _is_group(cmd):
        ctx = _ctx(cmd, path[-1])
        for name in cmd.list_commands(ctx):
            sub = cmd.get_command(ctx, name)
            if sub is not None and not getattr(sub, "hidden", False):
                yield from walk(sub, (*path, name))


def _md(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|").replace("``", "`")


def _default(p: Any) -> str:
    if _is_option(p) and (p.is_flag and not p.secondary_opts) and not p.default:
        return ""
    d = p.default
    if d is None or d == () or callable(d) or (_is_option(p) and p.show_default is False):
        return ""
    if isinstance(d, (list, tuple)):
        return ", ".join(f"`{x}`" for x in d)
    return f"`{d}`"


def _annotation_text(tp: Any) -> str:
    import enum
    from pathlib import Path

    tp, _ = _unwrap(tp)
    if get_origin(tp) in (list, tuple):
        inner = [a for a in get_args(tp) if a is not Ellipsis]
        return (_annotation_text(inner[0]) if inner else "text") + ", repeatable"
    if get_origin(tp) is Literal:
        return " \\| ".join(f"`{c}`" for c in get_args(tp))
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return " \\| ".join(f"`{m.value}`" for m in tp)
    if isinstance(tp, type) and issubclass(tp, Path):
        return "path"
    names = {str: "text", int: "integer", float: "number", bool: "flag"}
    return names.get(tp, getattr(tp, "__name__", str(tp)))


def _type(p: Any) -> str:
    ptype = getattr(p, "type", None)
    if ptype is not None and hasattr(ptype, "choices"):
        return " \\| ".join(f"`{c}`" for c in ptype.choices)
    if _is_option(p) and p.is_flag:
        return "flag"
    desc = getattr(p, "type_descriptor", None)
    if desc is not None:
        return _annotation_text(desc.annotation)
    name = getattr(ptype, "name", str(ptype))
    return name.lower()


def _help(cmd: Command) -> str:
    text = (cmd.help or "").split("\b")[0]
    return "\n".join(line.strip() for line in text.strip().splitlines())


def command_section(path: tuple[str, ...], cmd: Command) -> str:
    name = " ".join(path)
    out = [f"## `{name}`\n" if len(path) > 1 else f"## `{name}` (the program)\n"]
    ctx = _ctx(cmd, path[-1])
    usage = re.sub(r"\{(\w+)\}", lambda m: m.group(1).upper(), " ".join(cmd.collect_usage_pieces(ctx)))
    out.append(f"```text\n{' '.join(path)} {usage}\n```\n")
    helptext = _help(cmd)
    if helptext:
        out.append(helptext + "\n")
    args = [p for p in cmd.params if _is_argument(p)]
    opts = [p for p in cmd.params if _is_option(p) and not p.hidden]
    if args:
        out.append("| argument | type | required |\n| --- | --- | --- |")
        for a in args:
            out.append(f"| `{(a.metavar or a.name or '').upper()}` | {_type(a)} | {'yes' if a.required else 'no'} |")
        out.append("")
    if opts:
        out.append("| option | type | default | what it does |\n| --- | --- | --- | --- |")
        for o in opts:
            names = ", ".join(f"`{n}`" for n in (*o.opts, *o.secondary_opts))
            out.append(f"| {names} | {_type(o)} | {_default(o)} | {_md(o.help or '')} |")
        out.append("")
    if _is_group(cmd):
        subs = [n for n in cmd.list_commands(ctx) if not getattr(cmd.get_command(ctx, n), "hidden", False)]
        if subs:
            out.append("Commands: " + ", ".join(f"[`{n}`](#{_anchor((*path, n))})" for n in subs) + ".\n")
    return "\n".join(out) + "\n"


def _anchor(path: tuple[str, ...]) -> str:
    return "-".join(path).replace("_", "-")


def cli_reference() -> str:
    """The page of every command: usage, arguments, options with types and defaults."""
    root = cli_command()
    cmds = list(walk(root))
    lines = [
        "# Commands\n",
        GENERATED,
        "Every command and option of `exo`, read from the program itself when this site was built "
        "(`exo COMMAND --help` prints the same). Exit status: 0 done, 2 bad input (one sentence "
        "naming the file or option), 3 a safety stop, 4 the trial files could not be written, "
        "130 stopped by Ctrl-C or SIGTERM.\n",
        "| command | what it does |\n| --- | --- |",
    ]
    for path, cmd in cmds[1:]:
        first = _help(cmd).split("\n\n")[0].replace("\n", " ")
        lines.append(f"| [`{' '.join(path[1:])}`](#{_anchor(path)}) | {_md(first)} |")
    lines.append("")
    for path, cmd in cmds:
        lines.append(command_section(path, cmd))
    return "\n".join(lines)


# --- file keys from the schema dataclasses -----------------------------------------------------
def _unwrap(tp: Any) -> tuple[Any, bool]:
    """``X | None`` -> (X, True)."""
    if get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def _type_text(tp: Any) -> str:
    tp, optional = _unwrap(tp)
    if get_origin(tp) is Literal:
        text = " \\| ".join(f'`"{c}"`' if isinstance(c, str) else f"`{c}`" for c in get_args(tp))
    elif tp is float:
        text = "number"
    elif tp is int:
        text = "integer"
    elif tp is bool:
        text = "true/false"
    elif tp is str:
        text = "string"
    elif get_origin(tp) in (tuple, list):
        inner = [a for a in get_args(tp) if a is not Ellipsis]
        text = "list of " + (_type_text(inner[0]) if inner else "values")
    elif get_origin(tp) is dict or tp is dict:
        text = "table"
    else:
        text = getattr(tp, "__name__", str(tp))
    return text + (" (optional)" if optional else "")


def _value_text(v: Any) -> str:
    if v is dataclasses.MISSING:
        return "**required**"
    if isinstance(v, float):
        return f"`{v:.6g}`" if math.isfinite(v) else f"`{v}`"
    if isinstance(v, str):
        return f'`"{v}"`'
    if isinstance(v, bool):
        return "`true`" if v else "`false`"
    if v is None:
        return "(none)"
    if isinstance(v, (tuple, list)) and not v:
        return "`[]`"
    if isinstance(v, dict) and not v:
        return "`{}`"
    return f"`{v}`"


def _range_text(meta: Any) -> str:
    parts = []
    for key, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
        if meta.get(key) is not None:
            parts.append(f"{sym} {meta[key]:g}")
    return ", ".join(parts)


def _default_of(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _is_dc(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def schema_tables(cls: type[Any], prefix: str = "") -> list[tuple[str, str, list[list[str]]]]:
    """(table name, its docstring, rows of key | type | default | unit | range | source) of a
    dataclass tree: nested dataclasses are TOML tables, lists of dataclasses arrays of tables."""
    hints = get_type_hints(cls)
    rows: list[list[str]] = []
    nested: list[tuple[str, str, list[list[str]]]] = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = hints[f.name]
        inner, _ = _unwrap(tp)
        meta = f.metadata
        key = f"{prefix}{f.name}"
        seq = get_origin(inner) in (tuple, list) and [a for a in get_args(inner) if a is not Ellipsis]
        if _is_dc(inner):
            nested += schema_tables(inner, key + ".")
            continue
        if seq and _is_dc(seq[0]):
            nested += schema_tables(seq[0], f"[{key}]" + ".")
            continue
        source = meta.get("doc") or meta.get("source") or ""
        rows.append(
            [
                f"`{f.name}`",
                _type_text(tp),
                _value_text(_default_of(f)),
                meta.get("unit", "") or "",
                _range_text(meta),
                _md(str(source)),
            ]
        )
    name = prefix.rstrip(".") or "(top level)"
    doc = " ".join((cls.__doc__ or "").strip().split("\n\n")[0].split()).replace("``", "`")
    if doc.startswith(f"{cls.__name__}("):  # the dataclass's generated signature
        doc = ""
    return [(name, doc, rows), *nested] if rows else nested


def schema_reference(cls: type[Any], title: str, intro: str, prefix: str = "") -> str:
    out = [f"# {title}\n", GENERATED, intro + "\n"]
    for name, doc, rows in schema_tables(cls, prefix):
        if name == "(top level)":
            out.append("## Top-level keys\n")
        elif name.startswith("["):  # an array of tables: [[subjects]], and its tables [subjects.motion]
            base, _, rest = name[1:].partition("]")
            out.append(f"## `[[{base}]]`\n" if not rest else f"## `[{base}{rest}]` (in each `[[{base}]]`)\n")
        else:
            out.append(f"## `[{name}]`\n")
        if doc:
            out.append(doc + "\n")
        out.append("| key | type | default | unit | range | source / meaning |\n| --- | --- | --- | --- | --- | --- |")
        out += ["| " + " | ".join(r) + " |" for r in rows]
        out.append("")
    return "\n".join(out) + "\n"


def protocol_reference() -> str:
    from exo_cli.protocol.schema import ProtocolBody

    return schema_reference(
        ProtocolBody,
        "Protocol file keys",
        "A protocol (`protocols/*.toml`) says what a trial runs. Every key is checked when the "
        "file is read: an unknown key, a wrong type or a value out of range is one sentence naming "
        "the file and the dotted key path, exit status 2. SI units; names carry them. "
        "`exo run-trial --set KEY=VALUE` overrides one key for a run. The `[plant]` table and each "
        "subject's `plant` table take the keys of [the plant file](plant-keys.md).",
    )


def rig_reference() -> str:
    from exo_cli.rig.config import RigConfig

    return schema_reference(
        RigConfig,
        "Rig file keys",
        "A rig file (`--rig rig.toml`) describes one rig: the CAN link to the drive, the IMU's "
        "serial line, limits that can only make the protocol's stricter, the load cell's source, "
        "the drive's protocol and direction, real-time scheduling and the LSL streams recorded "
        "with every trial. `[can]` and `[imu]` are required.",
    )


def plant_reference() -> str:
    from exo_cli.plant_params import SimParams

    return schema_reference(
        SimParams,
        "Plant parameter keys",
        "The keys of a protocol's `[plant]` table, of a subject's `plant` table and of a plant "
        "file's `[plant]` (`exo-plant/1`, written by `exo identify`). Defaults are the nominal "
        "values; each names its source: [P] the paper, [L] literature, [E] an engineering "
        "estimate (its range given), [D] derived. Precedence, lowest first: these defaults, the "
        "protocol's `[plant]`, the subject's `plant`, a plant file given with `--plant-params`.",
    )


def trial_datasets() -> str:
    """The datasets of /signals, /truth and /timing with dtype, unit and meaning."""
    import numpy as np

    from exo_cli.trial import schema

    out = [GENERATED]
    for group, chans in (("signals", schema.SIGNALS), ("truth", schema.TRUTH), ("timing", schema.TIMING)):
        out.append(f"### `/{group}`\n")
        out.append("| dataset | dtype | unit | meaning | precision |\n| --- | --- | --- | --- | --- |")
        for c in chans:
            prec = f"{c.precision:.3g}" if getattr(c, "precision", None) else "exact"
            out.append(f"| `{c.name}` | {np.dtype(c.dtype).name} | {c.unit or '1'} | {_md(c.description)} | {prec} |")
        out.append("")
    return "\n".join(out)


# --- the analysis JSON, from a real run ------------------------------------------------------
def _outline(value: Any, path: str, rows: list[list[str]], depth: int) -> None:
    """Rows of (key path, JSON type, example) of a JSON document; lists show their first item."""
    kind = {dict: "object", list: "array", str: "string", bool: "boolean", type(None): "null"}.get(
        type(value), "number"
    )
    if path:
        example = ""
        if kind in ("string", "number", "boolean", "null"):
            text = json_dumps(value)
            example = f"`{text[:60]}`" if len(text) <= 60 else f"`{text[:57]}...`"
        rows.append([f"`{path}`", kind, example])
    if depth <= 0:
        return
    if isinstance(value, dict):
        for k, v in value.items():
            _outline(v, f"{path}.{k}" if path else k, rows, depth - 1)
    elif isinstance(value, list) and value:
        _outline(value[0], f"{path}[]", rows, depth - 1)


def json_dumps(value: Any) -> str:
    import json

    return json.dumps(value, default=str)


def analysis_json() -> str:
    """The ``exo analyze --json`` document of one simulated cycle (S1, seed 0), as an outline
    of its keys with their JSON type and this run's value."""
    import tempfile
    from pathlib import Path

    from exo_cli.analysis import analyze_files
    from exo_cli.protocol import load_protocol
    from exo_cli.run.session import SessionOptions, run_session

    root = Path(__file__).resolve().parents[2]
    with tempfile.TemporaryDirectory() as tmp:
        proto = load_protocol(root / "protocols" / "stoop-8s.toml")
        run_session(proto, [proto.subject("S1")], SessionOptions(cycles=2, out=Path(tmp), seed=0))
        doc = analyze_files([tmp])
    rows: list[list[str]] = []
    _outline(doc, "", rows, depth=6)
    out = [GENERATED, "| key | JSON type | value in a 2-cycle simulated trial (S1, seed 0) |", "| --- | --- | --- |"]
    out += ["| " + " | ".join(_md(c) for c in r) + " |" for r in rows]
    return "\n".join(out) + "\n"
