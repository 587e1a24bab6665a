"""External streams of a trial file: ``/streams/<name>/`` (contract: design/emg.md, "Where EMG
lives in a trial file"; design/trial-format.md, ``/streams/<name>``).

One group per recorded stream (EMG, a force plate, motion capture, the simulated subject's EMG):

- ``data`` (N x C, float32, in the stream's unit: EMG in volts),
- ``time_lsl`` (N, float64, s: the LSL time stamps exactly as received),
- ``time`` (N, float64, s: trial time, from ``time_lsl`` through the stream's clock offsets and
  the trial's ``/clock``),
- ``clock_offsets`` (M x 2, float64: local LSL time, offset from ``time_correction()``),
- attributes ``name``, ``type``, ``source_id``, ``nominal_rate_hz`` (0: irregular),
  ``info_xml``, ``channel_labels``, ``channel_units``, for EMG ``muscles``, ``sides``,
  ``levels``, and ``gaps`` (jumps in ``time_lsl`` longer than 2 nominal periods) and
  ``samples_expected``.

API (every other module writes and reads ``/streams`` through this one)::

    meta = StreamMeta(name="emg", type="EMG", source_id="...", nominal_rate_hz=2000.0,
                      channel_labels=("LT_L1_L", ...), channel_units=("V", ...),
                      muscles=(...), sides=(...), levels=(...))   # info_xml optional

    # whole stream at once (the simulated subject, exo attach): into an open h5py.File
    write_stream(f, meta, data, time_lsl, time, clock_offsets, samples_expected=n)

    # incrementally (the rig's writer process): same conventions as the trial writer
    app = StreamAppender.create(f, meta)         # or StreamAppender.reopen(f, "emg")
    app.append(data_block, time_lsl_block, time_block)   # any number of rows, any time
    app.add_offsets([(lsl_now, offset)])          # every <= 5 s
    app.set_expected(n)                           # when known (at the end)
    f.flush()                                     # the caller's flush makes it durable

    # read back, validated (a file is untrusted input): one sentence naming file and dataset
    names = stream_names(path)                    # [] for a file without /streams
    s = read_stream(path, "emg")                  # StreamData: .meta, .data, .time, ...

Storage follows :mod:`exo_cli.trial.writer`: chunked and resizable along the rows, no filter
while the trial runs (a flush rewrites the last chunk in place, so a kill -9 leaves the file as
its last flush had it), shuffle + deflate when the trial file closes
(:func:`~exo_cli.trial.writer.compress_file` copies every chunked dataset); a stream written
whole, or into a file compressed as written, is compressed chunk by chunk as it is written
(``compressed``, :mod:`exo_cli.trial.chunks`; :meth:`StreamAppender.finish` writes its last
chunk). ``data`` keeps the
stream's float32 samples exactly; times are float64, exact. ``gaps`` is recounted at every
append (attributes are small), so a killed file's attributes match its rows up to the flush.

An appender only writes; making it durable is the owner's flush (the trial writer's flush in
the writer process, every 100 ms). The group is appended in the order ``time_lsl``, ``time``,
``data``; every dataset is resized in the same call, so a flushed file has equal lengths.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from exo_cli.errors import TrialFileError
from exo_cli.trial.chunks import ChunkAppender
from exo_cli.trial.layout import index_now

GROUP = "streams"
#: rows per chunk of a stream's datasets (2000 Hz EMG: about 2 s a chunk)
CHUNK_ROWS = 4096
OFFSET_CHUNK_ROWS = 64
#: a jump in ``time_lsl`` longer than this many nominal periods is a gap (design/emg.md)
GAP_PERIODS = 2.0
#: the ``filters`` attribute while the trial runs (compress_file swaps its first part on close)
_RUNNING = "none while the trial runs (compressed when it closes); exact"
_EMG_FIELDS = ("muscles", "sides", "levels")
_TEXT_ATTRS = ("name", "type", "source_id", "info_xml")
_TEXT_LISTS = ("channel_labels", "channel_units")

RoomFn = Callable[[int], None]


@dataclass(frozen=True)
class StreamMeta:
    """What a stream says about itself (its LSL ``StreamInfo``), as the group's attributes."""

    name: str
    type: str
    source_id: str
    nominal_rate_hz: float
    channel_labels: tuple[str, ...]
    channel_units: tuple[str, ...]
    info_xml: str = ""
    #: EMG only (from the protocol's montage, by channel): all three or none
    muscles: tuple[str, ...] | None = None
    sides: tuple[str, ...] | None = None
    levels: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        c = len(self.channel_labels)
        if not self.name or "/" in self.name or self.name in (".", ".."):
            raise ValueError(f"stream name {self.name!r} cannot name an HDF5 group")
        if c == 0 or len(self.channel_units) != c:
            raise ValueError(f"stream {self.name}: {c} channel labels but {len(self.channel_units)} units")
        emg = [getattr(self, k) for k in _EMG_FIELDS]
        if any(v is not None for v in emg) and any(v is None or len(v) != c for v in emg):
            raise ValueError(f"stream {self.name}: muscles, sides and levels must all be given, one per channel")
        if not (np.isfinite(self.nominal_rate_hz) and self.nominal_rate_hz >= 0):
            raise ValueError(f"stream {self.name}: nominal rate {self.nominal_rate_hz!r} Hz")

    @property
    def channel_count(self) -> int:
        return len(self.channel_labels)

    @property
    def has_montage(self) -> bool:
        return self.muscles is not None

    def attrs(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "name": self.name,
            "type": self.type,
            "source_id": self.source_id,
            "nominal_rate_hz": float(self.nominal_rate_hz),
            "info_xml": self.info_xml,
            "channel_labels": _strings(self.channel_labels),
            "channel_units": _strings(self.channel_units),
        }
        for key in _EMG_FIELDS:
            value = getattr(self, key)
            if value is not None:
                out[key] = _strings(value)
        return out


@dataclass
class StreamData:
    """One stream read back from a trial file (:func:`read_stream`)."""

    meta: StreamMeta
    data: np.ndarray  #: (N, C) float32
    time_lsl: np.ndarray  #: (N,) float64
    time: np.ndarray  #: (N,) float64, trial time
    clock_offsets: np.ndarray  #: (M, 2) float64
    gaps: int = 0
    samples_expected: int = 0
    extra_attrs: dict[str, Any] = field(default_factory=dict)

    @property
    def samples(self) -> int:
        return int(self.data.shape[0])


def _strings(values: Sequence[str]) -> np.ndarray:
    return np.array([str(v) for v in values], dtype=h5py.string_dtype())


def safe_name(name: str) -> str:
    """``name`` (an LSL stream's name) as a group name: ``/`` and control characters become ``_``."""
    out = "".join("_" if ch == "/" or not ch.isprintable() else ch for ch in name).strip()
    return out if out not in ("", ".", "..") else "stream"


def count_gaps(time_lsl: np.ndarray, nominal_rate_hz: float, previous: float | None = None) -> int:
    """Jumps in ``time_lsl`` longer than :data:`GAP_PERIODS` nominal periods (0 for an irregular
    stream); ``previous`` is the stamp before the first (an appended block)."""
    if nominal_rate_hz <= 0 or time_lsl.size == 0:
        return 0
    t = time_lsl if previous is None else np.concatenate([[previous], time_lsl])
    return int(np.count_nonzero(np.diff(t) > GAP_PERIODS / nominal_rate_hz))


def _as_block(meta: StreamMeta, data: Any, time_lsl: Any, time: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = np.asarray(data, dtype=np.float32)
    if d.ndim == 1 and meta.channel_count == 1:
        d = d[:, None]
    tl = np.asarray(time_lsl, dtype=np.float64).reshape(-1)
    tt = np.asarray(time, dtype=np.float64).reshape(-1)
    if d.ndim != 2 or d.shape[1] != meta.channel_count or not (d.shape[0] == tl.size == tt.size):
        raise ValueError(
            f"stream {meta.name}: a block of data {d.shape}, time_lsl {tl.shape}, time {tt.shape}; "
            f"expected N x {meta.channel_count}, N and N"
        )
    return d, tl, tt


class StreamAppender:
    """``/streams/<name>`` of an open trial file, appended to block by block (one thread)."""

    def __init__(self, group: h5py.Group, meta: StreamMeta, room: RoomFn | None = None) -> None:
        self.group = group
        self.meta = meta
        self.room = room  #: reserve this many bytes before the datasets grow (TrialWriter.room.ensure)
        self._ds = {k: group[k] for k in ("data", "time_lsl", "time", "clock_offsets")}
        #: a stream created compressed: whole chunks compressed as written (exo_cli.trial.chunks),
        #: the rest by :meth:`finish`
        self._packed: dict[str, ChunkAppender] = {}
        self.rows = int(self._ds["time_lsl"].shape[0])
        self.gaps = int(group.attrs.get("gaps", 0))
        self._last = float(self._ds["time_lsl"][-1]) if self.rows else None

    @classmethod
    def create(
        cls,
        f: h5py.File | h5py.Group,
        meta: StreamMeta,
        *,
        room: RoomFn | None = None,
        chunk_rows: int = CHUNK_ROWS,
        compressed: bool = False,
    ) -> StreamAppender:
        """A new, empty group ``/streams/<meta.name>``; refused if it exists. ``compressed``: with
        the closed file's filters from the start, each whole chunk compressed as it is written
        (a file written whole, or compressed as written: not a rig's running file); call
        :meth:`finish` after the last rows."""
        from exo_cli.trial.writer import STORAGE

        filters = STORAGE.filters() if compressed else {}
        filters_text = f"{STORAGE.closed_filters}; exact" if compressed else _RUNNING
        parent = f.require_group(GROUP)
        if "description" not in parent.attrs:
            parent.attrs["description"] = "external streams recorded with the trial (design/emg.md)"
        if meta.name in parent:
            raise ValueError(f"/{GROUP}/{meta.name} exists already")
        grp = parent.create_group(meta.name)
        try:
            c = meta.channel_count
            specs = (
                (
                    "data",
                    (0, c),
                    (None, c),
                    np.float32,
                    (chunk_rows, c),
                    _unit(meta),
                    "samples, N x C, one column per channel",
                ),
                ("time_lsl", (0,), (None,), np.float64, (chunk_rows,), "s", "LSL time stamps exactly as received"),
                (
                    "time",
                    (0,),
                    (None,),
                    np.float64,
                    (chunk_rows,),
                    "s",
                    "trial time: time_lsl through clock_offsets and /clock",
                ),
                (
                    "clock_offsets",
                    (0, 2),
                    (None, 2),
                    np.float64,
                    (OFFSET_CHUNK_ROWS, 2),
                    "s",
                    "local LSL time, offset from time_correction() (add to time_lsl)",
                ),
            )
            for name, shape, maxshape, dtype, chunks, unit, text in specs:
                ds = grp.create_dataset(name, shape=shape, maxshape=maxshape, dtype=dtype, chunks=chunks, **filters)
                index_now(ds)
                ds.attrs["unit"] = unit
                ds.attrs["description"] = text
                ds.attrs["filters"] = filters_text
            for key, value in meta.attrs().items():
                grp.attrs[key] = value
            grp.attrs["gaps"] = 0
            grp.attrs["samples_expected"] = 0
        except BaseException:
            del parent[meta.name]
            raise
        app = cls(grp, meta, room)
        if compressed:
            app._packed = {k: ChunkAppender(grp[k], STORAGE.deflate_level) for k in ("time_lsl", "time", "data")}
        return app

    @classmethod
    def reopen(cls, f: h5py.File | h5py.Group, name: str, *, room: RoomFn | None = None) -> StreamAppender:
        """An existing group (a writer process that took over a file), validated first."""
        grp = f[GROUP][name]
        meta = _meta_of(grp, str(getattr(f, "filename", "")) or "the trial file", name)
        return cls(grp, meta, room)

    def append(self, data: Any, time_lsl: Any, time: Any) -> int:
        """Append N rows (N x C samples, N LSL stamps, N trial times); returns N."""
        d, tl, tt = _as_block(self.meta, data, time_lsl, time)
        n = tl.size
        if not n:
            return 0
        if self.room is not None:
            self.room(n * (d.shape[1] * 4 + 16))
        for key, block in (("time_lsl", tl), ("time", tt), ("data", d)):
            ds = self._ds[key]
            if self._packed:
                self._packed[key].append(np.asarray(block, dtype=ds.dtype))
                continue
            ds.resize(self.rows + n, axis=0)
            ds[self.rows :] = block
        new_gaps = count_gaps(tl, self.meta.nominal_rate_hz, self._last)
        if new_gaps:  # an attribute write costs about as much as a dataset's append: only on change
            self.gaps += new_gaps
            self.group.attrs["gaps"] = self.gaps
        self._last = float(tl[-1])
        self.rows += n
        return n

    def add_offsets(self, rows: Any) -> None:
        """Append (local LSL time, offset) pairs from ``time_correction()``."""
        r = np.asarray(rows, dtype=np.float64).reshape(-1, 2)
        if not r.shape[0]:
            return
        ds = self._ds["clock_offsets"]
        n0 = int(ds.shape[0])
        ds.resize(n0 + r.shape[0], axis=0)
        ds[n0:] = r

    def finish(self) -> None:
        """The last, partly filled chunk of a stream created ``compressed`` (nothing otherwise)."""
        for app in self._packed.values():
            app.finish()

    def set_expected(self, samples_expected: int) -> None:
        self.group.attrs["samples_expected"] = int(samples_expected)

    def set_attrs(self, attrs: dict[str, Any]) -> None:
        for key, value in attrs.items():
            self.group.attrs[key] = value


def _unit(meta: StreamMeta) -> str:
    units = set(meta.channel_units)
    return units.pop() if len(units) == 1 else "per channel: see channel_units"


def write_stream(
    f: h5py.File | h5py.Group,
    meta: StreamMeta,
    data: Any,
    time_lsl: Any,
    time: Any,
    clock_offsets: Any = (),
    *,
    samples_expected: int | None = None,
    extra_attrs: dict[str, Any] | None = None,
    chunk_rows: int = CHUNK_ROWS,
    compressed: bool = False,
) -> h5py.Group:
    """Write a whole stream as ``/streams/<meta.name>`` of the open file ``f`` (refused if it
    exists). ``samples_expected`` defaults to rate x the stamps' span + 1 (0 if irregular).
    ``compressed``: shuffle + deflate now (a closed file; a running one is compressed on close)."""
    d, tl, tt = _as_block(meta, data, time_lsl, time)
    app = StreamAppender.create(f, meta, chunk_rows=max(1, min(chunk_rows, max(tl.size, 1))), compressed=compressed)
    app.append(d, tl, tt)
    app.finish()
    app.add_offsets(clock_offsets)
    if samples_expected is None:
        samples_expected = expected_from_span(tl, meta.nominal_rate_hz)
    app.set_expected(samples_expected)
    if extra_attrs:
        app.set_attrs(extra_attrs)
    return app.group


def expected_from_span(time_lsl: np.ndarray, nominal_rate_hz: float) -> int:
    """Samples a regular stream sends between its first and last stamp, both included."""
    if nominal_rate_hz <= 0 or time_lsl.size == 0:
        return 0
    return int(round((float(time_lsl[-1]) - float(time_lsl[0])) * nominal_rate_hz)) + 1


# --- reading -------------------------------------------------------------------------------


def stream_names(source: str | Path | h5py.File) -> list[str]:
    """The names of the streams in a trial file (``[]`` without ``/streams``)."""
    if isinstance(source, h5py.File | h5py.Group):
        grp = source.get(GROUP)
        return sorted(k for k, v in grp.items() if isinstance(v, h5py.Group)) if isinstance(grp, h5py.Group) else []
    path = Path(source)
    with _open(path) as f:
        return stream_names(f)


def _open(path: Path) -> h5py.File:
    try:
        return h5py.File(path, "r")
    except OSError as err:
        raise TrialFileError(f"{path}: not a readable HDF5 file ({str(err).splitlines()[0]}).") from None


def read_stream(source: str | Path | h5py.File, name: str) -> StreamData:
    """``/streams/<name>`` of a trial file, validated (dtypes, shapes, lengths, attributes);
    raises :class:`~exo_cli.errors.TrialFileError` with one sentence naming file and dataset."""
    if not isinstance(source, h5py.File | h5py.Group):
        path = Path(source)
        with _open(path) as f:
            return read_stream(f, name)
    label = str(getattr(source, "filename", "") or "the trial file")
    where = f"/{GROUP}/{name}"
    grp = source.get(GROUP)
    if not isinstance(grp, h5py.Group) or not isinstance(grp.get(name), h5py.Group):
        raise TrialFileError(f"{label}: no stream {where} in this file.")
    g = grp[name]
    meta = _meta_of(g, label, name)
    c = meta.channel_count
    arrays: dict[str, np.ndarray] = {}
    for key, ndim in (("data", 2), ("time_lsl", 1), ("time", 1), ("clock_offsets", 2)):
        ds = g.get(key)
        if not isinstance(ds, h5py.Dataset):
            raise TrialFileError(f"{label}: {where}/{key} is missing.")
        if ds.dtype.kind != "f":
            raise TrialFileError(f"{label}: {where}/{key} holds {ds.dtype} values, not floating-point numbers.")
        if ds.ndim != ndim:
            raise TrialFileError(f"{label}: {where}/{key} has {ds.ndim} dimensions, not {ndim}.")
        try:
            arrays[key] = np.asarray(ds[()])
        except OSError as err:
            raise TrialFileError(f"{label}: {where}/{key} cannot be read ({str(err).splitlines()[0]}).") from None
    data, tl, tt, off = arrays["data"], arrays["time_lsl"], arrays["time"], arrays["clock_offsets"]
    if data.shape[1] != c:
        raise TrialFileError(f"{label}: {where}/data has {data.shape[1]} columns but {c} channel labels.")
    if off.shape[1] != 2:
        raise TrialFileError(f"{label}: {where}/clock_offsets has {off.shape[1]} columns, not 2.")
    n = data.shape[0]
    if tl.shape[0] != n or tt.shape[0] != n:
        raise TrialFileError(
            f"{label}: {where} has datasets of unequal length (data {n}, time_lsl {tl.shape[0]}, time {tt.shape[0]})."
        )
    for key, arr in (("time_lsl", tl), ("time", tt), ("clock_offsets", off)):
        if not np.all(np.isfinite(arr)):
            raise TrialFileError(f"{label}: {where}/{key} holds values that are not finite numbers.")
    if n > 1 and np.any(np.diff(tl) < 0):
        raise TrialFileError(f"{label}: {where}/time_lsl goes backwards.")
    gaps = _int_attr(g, "gaps", label, where)
    expected = _int_attr(g, "samples_expected", label, where)
    known = {*_TEXT_ATTRS, *_TEXT_LISTS, *_EMG_FIELDS, "nominal_rate_hz", "gaps", "samples_expected"}
    extra = {k: _plain(v) for k, v in g.attrs.items() if k not in known}
    return StreamData(
        meta=meta,
        data=data.astype(np.float32, copy=False),
        time_lsl=tl.astype(np.float64, copy=False),
        time=tt.astype(np.float64, copy=False),
        clock_offsets=off.astype(np.float64, copy=False),
        gaps=gaps,
        samples_expected=expected,
        extra_attrs=extra,
    )


def _plain(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode(errors="replace")
    if isinstance(value, np.ndarray) and value.dtype.kind in "OS":
        return [v.decode(errors="replace") if isinstance(v, bytes) else str(v) for v in value.tolist()]
    return value


def _int_attr(g: h5py.Group, key: str, label: str, where: str) -> int:
    value = g.attrs.get(key, 0)
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value[()]
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer) or value < 0:
        raise TrialFileError(f"{label}: {where} attribute '{key}' is not a count ({value!r}).")
    return int(value)


def _text_attr(g: h5py.Group, key: str, label: str, where: str, *, required: bool = True) -> str:
    if key not in g.attrs:
        if required:
            raise TrialFileError(f"{label}: {where} lacks the attribute '{key}'.")
        return ""
    value = _plain(g.attrs[key])
    if not isinstance(value, str):
        raise TrialFileError(f"{label}: {where} attribute '{key}' is not text.")
    return value


def _list_attr(g: h5py.Group, key: str, label: str, where: str) -> tuple[str, ...] | None:
    if key not in g.attrs:
        return None
    value = g.attrs[key]
    if isinstance(value, str | bytes):
        value = np.array([value], dtype=object)
    if not isinstance(value, np.ndarray) or value.ndim != 1 or value.dtype.kind not in "OSU":
        raise TrialFileError(f"{label}: {where} attribute '{key}' is not a list of text.")
    return tuple(str(v) for v in _plain(value.astype(object)))


def _meta_of(g: h5py.Group, label: str, name: str) -> StreamMeta:
    where = f"/{GROUP}/{name}"
    text = {k: _text_attr(g, k, label, where, required=k != "info_xml") for k in _TEXT_ATTRS}
    rate = g.attrs.get("nominal_rate_hz")
    if isinstance(rate, np.ndarray) and rate.shape == ():
        rate = rate[()]
    if isinstance(rate, bool | np.bool_) or not isinstance(rate, int | float | np.integer | np.floating):
        raise TrialFileError(f"{label}: {where} attribute 'nominal_rate_hz' is missing or not a number.")
    labels = _list_attr(g, "channel_labels", label, where)
    units = _list_attr(g, "channel_units", label, where)
    if labels is None or units is None:
        raise TrialFileError(f"{label}: {where} lacks the attribute 'channel_labels' or 'channel_units'.")
    emg = {k: _list_attr(g, k, label, where) for k in _EMG_FIELDS}
    try:
        return StreamMeta(
            name=text["name"] or name,
            type=text["type"],
            source_id=text["source_id"],
            nominal_rate_hz=float(rate),
            channel_labels=labels,
            channel_units=units,
            info_xml=text["info_xml"],
            **emg,
        )
    except ValueError as err:
        raise TrialFileError(f"{label}: {where}: {err}.") from None
