"""A minimal XDF writer for tests, from the XDF specification (https://github.com/sccn/xdf,
"Specifications"): the magic ``XDF:``, then chunks of [NumLengthBytes][Length][Tag][Content],
with tags 1 FileHeader, 2 StreamHeader, 3 Samples, 4 ClockOffset, 6 StreamFooter. No library
writes XDF (LabRecorder is a C++ application), so the tests write their own."""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np


def _varlen(n: int) -> bytes:
    if n < 256:
        return struct.pack("<BB", 1, n)
    if n < 2**32:
        return struct.pack("<BI", 4, n)
    return struct.pack("<BQ", 8, n)


def _chunk(tag: int, content: bytes) -> bytes:
    body = struct.pack("<H", tag) + content
    return _varlen(len(body)) + body


@dataclass
class XdfStream:
    stream_id: int
    name: str
    type: str
    labels: list[str]
    srate: float
    fmt: str  # "double64" or "string"
    stamps: np.ndarray  # on the sender's clock
    values: list[list[str]] | np.ndarray
    source_id: str = ""
    offsets: list[tuple[float, float]] = field(default_factory=list)  # (collection time, recorder - sender)

    def header_xml(self) -> str:
        chans = "".join(f"<channel><label>{escape(lab)}</label><unit>1</unit></channel>" for lab in self.labels)
        return (
            f'<?xml version="1.0"?><info><name>{escape(self.name)}</name><type>{escape(self.type)}</type>'
            f"<channel_count>{len(self.labels)}</channel_count><nominal_srate>{self.srate!r}</nominal_srate>"
            f"<channel_format>{self.fmt}</channel_format><source_id>{escape(self.source_id)}</source_id>"
            f"<created_at>0</created_at><desc><channels>{chans}</channels></desc></info>"
        )

    def samples(self) -> bytes:
        out = bytearray(struct.pack("<I", self.stream_id) + _varlen(len(self.stamps)))
        for i, ts in enumerate(self.stamps):
            out += struct.pack("<Bd", 8, float(ts))
            if self.fmt == "string":
                for v in self.values[i]:
                    b = str(v).encode()
                    out += _varlen(len(b)) + b
            else:
                out += np.asarray(self.values[i], dtype="<f8").tobytes()
        return bytes(out)

    def footer_xml(self) -> str:
        offs = "".join(f"<offset><time>{t!r}</time><value>{v!r}</value></offset>" for t, v in self.offsets)
        return (
            f'<?xml version="1.0"?><info><first_timestamp>{float(self.stamps[0])!r}</first_timestamp>'
            f"<last_timestamp>{float(self.stamps[-1])!r}</last_timestamp><sample_count>{len(self.stamps)}"
            f"</sample_count><clock_offsets>{offs}</clock_offsets></info>"
        )


def write_xdf(path: Path, streams: list[XdfStream]) -> Path:
    """Headers, the samples in chunks of 100, the clock offsets, the footers."""
    out = bytearray(b"XDF:")
    out += _chunk(1, b'<?xml version="1.0"?><info><version>1.0</version></info>')
    for s in streams:
        out += _chunk(2, struct.pack("<I", s.stream_id) + s.header_xml().encode())
    for s in streams:
        for lo in range(0, len(s.stamps), 100):
            part = XdfStream(
                s.stream_id, s.name, s.type, s.labels, s.srate, s.fmt, s.stamps[lo : lo + 100], s.values[lo : lo + 100]
            )
            out += _chunk(3, part.samples())
        for t, v in s.offsets:
            out += _chunk(4, struct.pack("<Idd", s.stream_id, t, v))
    for s in streams:
        out += _chunk(6, struct.pack("<I", s.stream_id) + s.footer_xml().encode())
    path.write_bytes(bytes(out))
    return path
