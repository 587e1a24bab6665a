"""The rig's CAN layout, loaded from the DBC file shipped in the package (``exo_rig.dbc``).

``design/rig-interface.md`` fixes the frames; the DBC file states them for cantools, so that a
lab with another drive edits a DBC file, not Python. Frame identifiers and signal names are
read from the file, never repeated as numbers elsewhere. cantools is imported here only (this
module is imported only when the rig is used: ``exo --help`` stays fast).
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

DBC_NAME = "exo_rig.dbc"

#: message names in the DBC file (rig-interface.md: 0x200, 0x281, 0x282)
DRIVE_COMMAND = "DriveCommand"
DRIVE_STATUS = "DriveStatus"
DRIVE_SENSORS = "DriveSensors"


@dataclass(frozen=True)
class RigDatabase:
    """The three frames of rig-interface.md as cantools messages, and where they came from."""

    db: Any
    command: Any  #: 0x200 DriveCommand, host -> drive, once per tick
    status: Any  #: 0x281 DriveStatus, drive -> host, once per received command
    sensors: Any  #: 0x282 DriveSensors, drive -> host, right after DriveStatus
    path: str
    sha256: str


def dbc_path() -> Path:
    """The DBC file inside the installed package."""
    return Path(str(resources.files("exo_cli.rig").joinpath(DBC_NAME)))


@functools.cache
def load_database(path: str | None = None) -> RigDatabase:
    """Load (once per process) the DBC file, the packaged one unless ``path`` is given."""
    import cantools

    p = Path(path) if path else dbc_path()
    db: Any = cantools.database.load_file(str(p), database_format="dbc", strict=True)
    digest = hashlib.sha256(p.read_bytes()).hexdigest()
    return RigDatabase(
        db=db,
        command=db.get_message_by_name(DRIVE_COMMAND),
        status=db.get_message_by_name(DRIVE_STATUS),
        sensors=db.get_message_by_name(DRIVE_SENSORS),
        path=str(p),
        sha256=digest,
    )


class FrameCodec:
    """One message's layout, derived once from its cantools definition, as a precompiled
    ``struct`` format: encode and decode without cantools in the 1 kHz tick.

    cantools costs about 6 us to encode (it range-checks through several calls) and 3 us to
    decode a frame (``design/engineering-notes.md``); here each is one ``struct`` call and a
    multiply per field. The DBC file stays the source of truth: the format, the scales, offsets,
    ranges and value tables all come from the cantools message, and :func:`frame_codec` returns
    None for a layout it cannot express (a signal not byte-aligned, big-endian, multiplexed, of
    an odd width): the caller then uses cantools. ``tests/rig/test_rig_dbc.py`` checks on random
    frames and values that both give the same bytes, the same values and the same refusals.

    :meth:`encode` takes the values in :attr:`names` order, refuses (``ValueError``) a value out
    of the DBC range exactly where cantools' strict encode raises (the same tolerance, a value in
    the signal's value table accepted); :meth:`decode` returns them in that order, scaled as
    cantools does (``raw * scale + offset``), and refuses a frame shorter than the message (a
    longer one is cut, as cantools' default ``allow_excess``).
    """

    def __init__(self, message: Any, fmt: str, signals: list[Any]) -> None:
        import struct

        self.message = message
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        self.names: tuple[str, ...] = tuple(s.name for s in signals)
        self.format = fmt
        # one function per direction, generated from the layout (the constants are the DBC's,
        # written with repr, which round-trips floats exactly): the conversions are cantools'
        # own formulas, inlined. The generated text is kept in ``source``.
        n = len(signals)
        args = ", ".join(f"v{i}" for i in range(n))
        raws = ", ".join(f"r{i}" for i in range(n))
        dec, enc = [], []
        for i, sig in enumerate(signals):
            choices = sig.conversion.choices
            # a signal with a value table (VAL_) converts like the plain one inside it
            c: Any = getattr(sig.conversion, "_conversion", None) if choices else sig.conversion
            kind = type(c).__name__
            if kind == "IdentityConversion":
                dec.append(f"r{i}")
                to_raw = f"v{i}" if c.is_float else f"round(v{i})"
            elif kind == "LinearIntegerConversion":
                dec.append(f"r{i} * {c.scale!r} + {c.offset!r}")
                to_raw = f"_int_raw(v{i}, {c.scale!r}, {c.offset!r})"
            elif kind == "LinearConversion":
                dec.append(f"r{i} * {c.scale!r} + {c.offset!r}")
                raw = f"(v{i} - {c.offset!r}) / {c.scale!r}"
                to_raw = raw if c.is_float else f"round({raw})"
            else:
                raise ValueError(f"{message.name}.{sig.name}: conversion {kind} has no fast path")
            enc.append(f"    r{i} = {to_raw}")
            # cantools' strict range check, with its tolerance; a raw value in the value table passes
            tol = abs(c.scale) * 1e-6
            checks = []
            if sig.minimum is not None:
                checks.append(f"v{i} < {sig.minimum - tol!r}")
            if sig.maximum is not None:
                checks.append(f"v{i} > {sig.maximum + tol!r}")
            if checks:
                cond = " or ".join(checks)
                if choices:
                    table = "{" + ", ".join(repr(k) for k in sorted(choices)) + "}"  # folded to a constant
                    cond = f"({cond}) and r{i} not in {table}"
                enc.append(f"    if {cond}:\n        raise ValueError(_range_error({i}, v{i}))")
        self.source = (
            f"def decode(data):\n    if len(data) < {self.length}:\n"
            "        raise ValueError(_short_error(len(data)))\n"
            f"    {raws}{',' if n == 1 else ''} = _unpack(data)\n"
            f"    return ({', '.join(dec)}{',' if n == 1 else ''})\n\n"
            f"def encode({args}):\n" + "\n".join(enc) + f"\n    return _pack({raws})\n"
        )
        packer = struct.Struct(fmt)
        scope: dict[str, Any] = {
            "_unpack": packer.unpack_from,
            "_pack": packer.pack,
            "_int_raw": _linear_int_raw,
            "_range_error": lambda i, v: f"{self.name}.{self.names[i]} = {v} is out of its DBC range",
            "_short_error": lambda got: f"{self.name}: {got} bytes instead of {self.length}",
        }
        exec(compile(self.source, f"<FrameCodec {self.name}>", "exec"), scope)
        self.decode: Callable[[bytes | bytearray], tuple[float | int, ...]] = scope["decode"]
        self.encode: Callable[..., bytes] = scope["encode"]


def _linear_int_raw(value: float, scale: int, offset: int) -> int:
    """cantools' LinearIntegerConversion.numeric_scaled_to_raw (exact when it divides)."""
    raw = value - offset
    quotient, remainder = divmod(raw, scale)
    return round(quotient if remainder == 0 else raw / scale)


_STRUCT_CODES = {
    (8, False): "B",
    (8, True): "b",
    (16, False): "H",
    (16, True): "h",
    (32, False): "I",
    (32, True): "i",
    (64, False): "Q",
    (64, True): "q",
}


def frame_codec(message: Any) -> FrameCodec | None:
    """A :class:`FrameCodec` for a cantools message whose signals are all little-endian, byte
    aligned, 8/16/32/64 bits wide (or 32/64-bit floats) and not multiplexed; else None."""
    if getattr(message, "is_multiplexed", lambda: False)() or getattr(message, "is_container", False):
        return None
    signals = sorted(message.signals, key=lambda s: s.start)
    fmt, pos = "<", 0
    for s in signals:
        if s.byte_order != "little_endian" or s.start % 8 or s.multiplexer_ids or s.is_multiplexer:
            return None
        code = {32: "f", 64: "d"}.get(s.length) if s.is_float else _STRUCT_CODES.get((s.length, bool(s.is_signed)))
        start = s.start // 8
        if code is None or start < pos:
            return None
        fmt += "x" * (start - pos) + code
        pos = start + s.length // 8
    if pos > message.length:
        return None
    fmt += "x" * (message.length - pos)
    try:
        return FrameCodec(message, fmt, signals)
    except ValueError:  # a conversion without a fast path
        return None


class CantoolsCodec:
    """The same interface as :class:`FrameCodec` through cantools itself (a layout the fast path
    cannot express)."""

    def __init__(self, message: Any) -> None:
        self.message = message
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        self.names: tuple[str, ...] = tuple(s.name for s in sorted(message.signals, key=lambda s: s.start))
        self.format = "(cantools)"

    def decode(self, data: bytes | bytearray) -> tuple[float | int, ...]:
        d = self.message.decode(bytes(data), decode_choices=False)
        return tuple(d[n] for n in self.names)

    def encode(self, *values: float | int) -> bytes:
        try:
            return bytes(self.message.encode(dict(zip(self.names, values, strict=True))))
        except Exception as err:  # cantools' EncodeError: the same refusal as the fast path's
            raise ValueError(f"{self.name}: {err}") from None


def codec_for(message: Any) -> FrameCodec | CantoolsCodec:
    """The fast codec when the layout allows it, else cantools."""
    return frame_codec(message) or CantoolsCodec(message)
