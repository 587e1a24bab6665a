"""Recording external LSL streams with a rig trial (the rig file's ``[[streams]]``, design/emg.md).

Two steps, in two places:

1. :func:`resolve_streams`, when the trial starts and before the drive is enabled
   (:func:`exo_cli.rig.session.open_rig_plant`, before the rig is even opened): every
   ``[[streams]]`` entry is looked up on the network by ``name``, ``type`` or both. A ``required``
   stream that is not found, a stream two outlets answer to, or an EMG stream that lacks a
   channel the protocol's ``[emg]`` montage names refuses the start in one sentence. What it
   returns (:class:`RecordSpec`, picklable) goes to the writer process.
2. :class:`StreamRecorder`, in the writer process beside h5py (never in the control loop):
   an inlet per stream, opened before the loop starts. At every drain of the trial writer
   (:class:`~exo_cli.trial.writer.BackgroundWriter`, every 100 ms) it pulls what the inlets
   received and appends it to ``/streams/<group>/`` (:mod:`exo_cli.trial.streams`) before the
   writer's flush, so a killed writer loses at most one flush interval of the streams too.

Times: ``time_lsl`` is each stamp as received; ``clock_offsets`` pairs (local LSL clock, the
inlet's ``time_correction()``) are taken at the start and every :data:`OFFSET_EVERY_S` (liblsl
measures in the background; design/emg.md asks for 5 s or less); ``time`` = ``time_lsl`` + the
median of the latest :data:`OFFSET_MEDIAN_OF` offsets - the LSL clock at trial time 0 (the
trial's ``/clock`` start pair, the same map the trial's own outlet stamps its rows with). The
median: one estimate taken while the machine was busy was 0.9 ms off on a loaded 2-CPU machine
(benchmarks/bench_lsl_record.py: 942 us with the latest offset, 21 us with the median).
Before the loop has started, samples wait in memory: their trial time is not known yet.

A stream whose outlet goes away (liblsl's lost connection) or that sends nothing for
:data:`STALL_S` is a ``stream-lost`` event; the trial goes on (an EMG dropout does not endanger
the wearer). When the trial ends the recorder waits up to :data:`TAIL_S` for samples stamped up
to the trial's end, and keeps everything that arrived by the last flush (samples after the end
included). ``samples_expected`` = nominal rate x (from the first sample to the later of the
trial's end and the last sample).

LSL streams are visible to the whole local network unless liblsl is told otherwise
(docs/how-to/lsl-emg.md: a loopback-only ``lsl_api.cfg``).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from exo_cli.errors import ConfigError
from exo_cli.stream.clock import TimeBase, import_pylsl
from exo_cli.trial.streams import StreamAppender, StreamMeta, safe_name

#: a ``time_correction()`` pair at least this often (design/emg.md: every 5 s or less)
OFFSET_EVERY_S = 1.0
#: the offset applied is the median of this many latest ``time_correction()`` pairs
OFFSET_MEDIAN_OF = 5
#: a regular stream silent this long (and at least 20 of its periods) is lost
STALL_S = 1.0
#: after the trial's end, wait this long at most for the samples stamped up to it
TAIL_S = 0.5
#: how long :func:`resolve_streams` looks for each stream
RESOLVE_TIMEOUT_S = 2.0
#: seconds of samples an inlet buffers (liblsl's own buffer, between two drains)
INLET_BUFFER_S = 60

EventFn = Callable[[str, str], None]


@dataclass(frozen=True)
class RecordSpec:
    """One stream to record, as resolved at the start (picklable: it crosses to the writer process)."""

    entry: str  #: how the rig file named it, for messages ("streams[0] (type 'EMG')")
    group: str  #: /streams/<group>
    predicate: str  #: the XPath the writer process finds the same outlet with
    meta: StreamMeta
    required: bool
    extra_attrs: Mapping[str, str] = field(default_factory=dict)


def _quote(value: str) -> str:
    return "'" + value.replace("'", "") + "'"


def entry_predicate(name: str, stype: str) -> str:
    parts = [f"name={_quote(name)}"] if name else []
    parts += [f"type={_quote(stype)}"] if stype else []
    return " and ".join(parts)


def _describe(i: int, name: str, stype: str) -> str:
    what = " and ".join(x for x in (f"name {name!r}" if name else "", f"type {stype!r}" if stype else "") if x)
    return f"streams[{i}] ({what})"


def channel_info(info: Any) -> tuple[list[str], list[str]]:
    """(labels, units) of a full StreamInfo (XDF meta-data: desc/channels/channel)."""
    n = int(info.channel_count())
    labels, units = [], []
    ch = info.desc().child("channels").child("channel")
    while not ch.empty():
        labels.append(ch.child_value("label"))
        units.append(ch.child_value("unit"))
        ch = ch.next_sibling()
    if len(labels) != n or not all(labels):
        return [f"ch{j}" for j in range(n)], [""] * n
    return labels, units


def resolve_streams(
    entries: Sequence[Any],
    montage: Sequence[Any] = (),
    *,
    source: str,
    timeout_s: float = RESOLVE_TIMEOUT_S,
    notes: list[str] | None = None,
) -> list[RecordSpec]:
    """Find the rig file's ``[[streams]]`` (``entries``: objects with ``name``, ``type``,
    ``required``, ``group``) on the network; ``montage``: the protocol's ``[emg]`` channels
    (``label``, ``muscle``, ``side``, ``level``), matched against an EMG stream's channel labels.
    Raises :class:`~exo_cli.errors.ConfigError` (one sentence, ``source`` named) for a required
    stream not found, an ambiguous entry or a montage label the stream lacks; an optional stream
    not found is a line in ``notes``."""
    if not entries:
        return []
    try:
        pylsl = import_pylsl()
    except (ImportError, RuntimeError, OSError) as err:
        if any(e.required for e in entries):
            raise ConfigError(
                f"{source}: names LSL streams to record, but pylsl/liblsl cannot be loaded ({err}); "
                "the drive was not enabled."
            ) from None
        if notes is not None:
            notes.append(f"no LSL stream recorded: pylsl/liblsl cannot be loaded ({err})")
        return []
    by_label = {str(c.label): c for c in montage}
    specs: list[RecordSpec] = []
    groups: set[str] = set()
    for i, e in enumerate(entries):
        what = _describe(i, e.name, e.type)
        pred = entry_predicate(e.name, e.type)
        found = pylsl.resolve_bypred(pred, minimum=1, timeout=timeout_s)
        if len({f.uid() for f in found}) == 1:  # it may answer on two interfaces; wait a moment for a second outlet
            found += pylsl.resolve_bypred(pred, minimum=2, timeout=min(0.2, timeout_s))
        uids = {f.uid(): f for f in found}
        if not uids:
            if e.required:
                raise ConfigError(
                    f"{source}: {what} is required but no such LSL stream was found within {timeout_s:g} s; "
                    "the drive was not enabled (start the stream or mark it required = false)."
                )
            if notes is not None:
                notes.append(f"{what}: no such LSL stream found; the trial runs without it")
            continue
        if len(uids) > 1:
            hosts = ", ".join(sorted(f"{f.name()}@{f.hostname()}" for f in uids.values()))
            raise ConfigError(
                f"{source}: {what} matches {len(uids)} LSL streams ({hosts}); name it by both name and type, "
                "or stop the other outlet; the drive was not enabled."
            )
        info = next(iter(uids.values()))
        inlet = pylsl.StreamInlet(info, max_buflen=1, recover=False)
        try:
            full = inlet.info(timeout=timeout_s)
        except Exception as err:
            raise ConfigError(f"{source}: {what}: the stream's description could not be read ({err}).") from None
        finally:
            inlet.close_stream()
        if full.channel_format() in (pylsl.cf_string, getattr(pylsl, "cf_undefined", -1)):
            raise ConfigError(
                f"{source}: {what} is a stream of text samples ({full.name()}); only numeric streams are recorded."
            )
        labels, units = channel_info(full)
        is_emg = full.type().upper() == "EMG"
        group = e.group or ("emg" if is_emg and by_label else safe_name(full.name()))
        if group in groups:
            raise ConfigError(
                f"{source}: {what} would be recorded as /streams/{group} like another entry; give it a group."
            )
        groups.add(group)
        emg: dict[str, tuple[str, ...]] = {}
        if is_emg and by_label:
            missing = [lab for lab in by_label if lab not in labels]
            if missing:
                raise ConfigError(
                    f"{source}: the protocol's EMG montage names channel {missing[0]!r}, which {what} "
                    f"({full.name()}) does not have (its channels: {', '.join(labels)}); the drive was not enabled."
                )
            emg = {
                "muscles": tuple(str(getattr(by_label.get(lab), "muscle", "")) for lab in labels),
                "sides": tuple(str(getattr(by_label.get(lab), "side", "")) for lab in labels),
                "levels": tuple(str(getattr(by_label.get(lab), "level", "")) for lab in labels),
            }
        factor_units = [_volts(u) if is_emg else None for u in units]
        meta = StreamMeta(
            name=group,
            type=full.type(),
            source_id=full.source_id(),
            nominal_rate_hz=max(0.0, float(full.nominal_srate())),
            channel_labels=tuple(labels),
            channel_units=tuple("V" if f is not None else (u or "1") for f, u in zip(factor_units, units, strict=True)),
            info_xml=full.as_xml(),
            **emg,
        )
        specs.append(
            RecordSpec(
                entry=what,
                group=group,
                predicate=f"source_id={_quote(full.source_id())}" if full.source_id() else pred,
                meta=meta,
                required=bool(e.required),
                extra_attrs={"lsl_name": full.name(), "hostname": full.hostname(), "source_units": ",".join(units)},
            )
        )
    return specs


#: voltage units an EMG stream may declare, and their factor to volts (design/emg.md: EMG in V)
_VOLTS = {"v": 1.0, "volt": 1.0, "volts": 1.0, "mv": 1e-3, "millivolts": 1e-3, "uv": 1e-6, "µv": 1e-6, "μv": 1e-6}
_VOLTS.update({"microvolts": 1e-6, "nv": 1e-9})


def _volts(unit: str) -> float | None:
    return _VOLTS.get(unit.strip().lower())


class _Stream:
    """One inlet and what it received since the last write."""

    def __init__(self, spec: RecordSpec, inlet: Any) -> None:
        self.spec = spec
        self.inlet = inlet
        self.scale = np.array(
            [
                (_volts(u) or 1.0) if spec.meta.type.upper() == "EMG" else 1.0
                for u in spec.extra_attrs.get("source_units", "").split(",")
            ]
            if spec.extra_attrs.get("source_units")
            else [1.0] * spec.meta.channel_count,
            dtype=np.float64,
        )
        if self.scale.size != spec.meta.channel_count:
            self.scale = np.ones(spec.meta.channel_count)
        self.pending: list[tuple[np.ndarray, np.ndarray]] = []
        self.offsets: list[tuple[float, float]] = []
        self.offset = 0.0
        self.last_offset_wall = -np.inf
        self.lost = False
        self.last_sample_wall = time.monotonic()
        self.first_stamp: float | None = None
        self.last_stamp: float | None = None
        self.received = 0
        self.appenders: dict[int, StreamAppender] = {}
        self.offsets_done: dict[int, int] = {}

    @property
    def stall_s(self) -> float:
        rate = self.spec.meta.nominal_rate_hz
        return max(STALL_S, 20.0 / rate) if rate > 0 else np.inf


class StreamRecorder:
    """The writer process's side: pull, then write into each trial file (module docstring).

    Called from the writer's thread only: :meth:`collect` at the start of each drain,
    :meth:`write` for each file before its flush, :meth:`finish` before the last drain,
    :meth:`close` at the end. ``emit(kind, message)`` queues an event in every file."""

    def __init__(self, specs: Sequence[RecordSpec], timebase: TimeBase, emit: EventFn) -> None:
        self.timebase = timebase
        self.emit = emit
        self.streams: list[_Stream] = []
        self.end_lsl: float | None = None
        pylsl = import_pylsl()
        self._pylsl = pylsl
        for spec in specs:  # each gets its group, even one lost before its first sample
            found = pylsl.resolve_bypred(spec.predicate, minimum=1, timeout=RESOLVE_TIMEOUT_S)
            st = _Stream(spec, None)
            self.streams.append(st)
            if not found:
                self._lose(st, "the stream found at the start is gone; nothing recorded")
                continue
            st.inlet = pylsl.StreamInlet(found[0], max_buflen=INLET_BUFFER_S, recover=False, as_numpy=True)
            try:
                st.inlet.open_stream(timeout=RESOLVE_TIMEOUT_S)
                self._offset(st, timeout=RESOLVE_TIMEOUT_S)
            except Exception as err:
                self._lose(st, f"could not be opened ({err}); nothing recorded")

    def _offset(self, st: _Stream, timeout: float = 0.0) -> None:
        now = time.monotonic()
        if now - st.last_offset_wall < OFFSET_EVERY_S:
            return
        off = float(st.inlet.time_correction(timeout=timeout))
        # the median of the last few: one estimate taken while the machine was busy can be off by
        # half a round trip (up to a millisecond measured on a loaded 2-CPU machine); the median of
        # OFFSET_MEDIAN_OF (a few seconds) follows a drift of 100 ppm within a quarter millisecond
        st.offset = float(np.median([o for _, o in st.offsets[1 - OFFSET_MEDIAN_OF :]] + [off]))
        st.last_offset_wall = now
        st.offsets.append((float(self._pylsl.local_clock()), off))

    def _lose(self, st: _Stream, why: str) -> None:
        if not st.lost:
            st.lost = True
            self.emit("stream-lost", f"/streams/{st.spec.group} ({st.spec.extra_attrs.get('lsl_name', '')}): {why}")

    def collect(self) -> None:
        """Take what every inlet has received (no waiting)."""
        lost_error = self._pylsl.util.LostError
        for st in self.streams:
            if st.lost:
                continue
            try:
                while True:
                    data, stamps = st.inlet.pull_chunk(timeout=0.0, max_samples=65536)
                    n = len(stamps)
                    if not n:
                        break
                    st.pending.append(
                        (np.asarray(data, dtype=np.float64).reshape(n, -1), np.asarray(stamps, dtype=np.float64))
                    )
                    st.received += n
                    st.last_sample_wall = time.monotonic()
                    st.first_stamp = float(stamps[0]) if st.first_stamp is None else st.first_stamp
                    st.last_stamp = float(stamps[-1])
                    if n < 65536:
                        break
                self._offset(st)
            except lost_error:
                self._lose(st, "the outlet went away (its sender stopped); the trial goes on without it")
                continue
            except Exception as err:  # liblsl's other failures: never the trial's
                self._lose(st, f"receiving failed ({err}); the trial goes on without it")
                continue
            if time.monotonic() - st.last_sample_wall > st.stall_s:
                self._lose(
                    st, f"no sample for {time.monotonic() - st.last_sample_wall:.1f} s; the trial goes on without it"
                )

    def write(self, b: int, f: Any, room: Callable[[int], None] | None = None) -> None:
        """Append what was collected to trial file ``b`` (``f``: its open h5py.File; ``room``:
        the writer's reserve before datasets grow), unless the trial's clock has not started
        (the samples wait)."""
        if not self.timebase.started:
            return
        lsl_t0 = self.timebase.lsl_at_start()
        for st in self.streams:
            app = st.appenders.get(b)
            if app is None:
                app = StreamAppender.create(f, st.spec.meta, room=room)
                app.set_attrs({**st.spec.extra_attrs, "time_source": _TIME_SOURCE})
                st.appenders[b] = app
                st.offsets_done[b] = 0
            for data, stamps in st.pending:
                app.append(data * st.scale, stamps, stamps + st.offset - lsl_t0)
            if len(st.offsets) > st.offsets_done[b] or self.end_lsl is not None:  # every second, and the last
                app.add_offsets(st.offsets[st.offsets_done[b] :])
                st.offsets_done[b] = len(st.offsets)
                app.set_expected(self._expected(st))

    def written(self) -> None:
        """Every file of the batch has this drain's samples: drop them from memory."""
        if self.timebase.started:
            for st in self.streams:
                st.pending.clear()

    def _expected(self, st: _Stream) -> int:
        rate = st.spec.meta.nominal_rate_hz
        if rate <= 0 or st.first_stamp is None or st.last_stamp is None:
            return 0
        first = st.first_stamp + st.offset
        last = max(st.last_stamp + st.offset, self.end_lsl if self.end_lsl is not None else -np.inf)
        return int(round((last - first) * rate)) + 1

    def finish(self, end_trial_s: float | None) -> None:
        """The trial has ended at trial time ``end_trial_s``: wait up to :data:`TAIL_S` for the
        samples stamped up to it, then collect (the last drain writes them)."""
        if end_trial_s is not None and self.timebase.started:
            self.end_lsl = self.timebase.lsl_at_start() + end_trial_s
        deadline = time.monotonic() + TAIL_S
        while True:
            self.collect()
            waiting = [
                st
                for st in self.streams
                if not st.lost
                and self.end_lsl is not None
                and (st.last_stamp is None or st.last_stamp + st.offset < self.end_lsl)
            ]
            if not waiting or time.monotonic() >= deadline:
                break
            time.sleep(0.01)

    def close(self) -> None:
        for st in self.streams:
            if st.inlet is not None:
                with contextlib.suppress(Exception):  # a stream already gone
                    st.inlet.close_stream()
        self.streams = []


_TIME_SOURCE = (
    f"time = time_lsl + the median of the latest {OFFSET_MEDIAN_OF} clock offsets - the LSL clock at trial "
    "time 0 (/clock's start pair)"
)


@dataclass(frozen=True)
class RecordSetup:
    """What the writer process needs to record: the specs and the trial's time base."""

    specs: tuple[RecordSpec, ...]
    timebase: TimeBase

    def open(self, emit: EventFn) -> StreamRecorder:
        return StreamRecorder(self.specs, self.timebase, emit)
