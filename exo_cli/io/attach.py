"""``exo attach``: streams of a LabRecorder (XDF) file copied into a trial file's ``/streams``.

Layout: :mod:`exo_cli.trial.streams` (design/emg.md). Alignment (the trial's LSL markers and its
``/clock``, as :mod:`exo_cli.analysis.xdf` does for a whole recording):

1. pyxdf reads the file twice: as received (``time_lsl``: each sender's stamps, no
   post-processing; the ClockOffset pairs become ``clock_offsets``) and with its clock
   synchronisation (every stamp on the recorder's clock);
2. the trial's marker stream (source id ``<the trial's stream id>/markers``, named in the trial's
   ``/clock`` attributes) was stamped on the trial machine's LSL clock: its stamps as received
   against the same stamps on the recorder's clock give the map recorder -> trial machine (a
   line; the offset alone for a single marker), wherever LabRecorder ran;
3. ``/clock`` (trial time against that LSL clock) gives the map onto trial time (a line through
   its pairs).

An XDF without the trial's markers cannot be aligned and is refused; so is a stream of text
samples named with ``--stream`` (without ``--stream`` text streams are skipped and said so).

The trial file is never written in place: the streams are added to a copy beside it, the copy is
read back (every new stream validated, every other dataset and attribute compared with the
original, byte for byte) and only then put in its place with ``os.replace``. An error at any
point leaves the original untouched and no partial group.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape

import h5py
import numpy as np

from exo_cli.errors import ExoError, TrialFileError
from exo_cli.trial.schema import STATUS_RUNNING
from exo_cli.trial.streams import GROUP, StreamMeta, read_stream, safe_name, stream_names, write_stream

#: voltage units an EMG stream may declare, and their factor to volts (design/emg.md: EMG in V)
VOLTS = {"v": 1.0, "volt": 1.0, "volts": 1.0, "mv": 1e-3, "millivolts": 1e-3, "uv": 1e-6, "µv": 1e-6, "μv": 1e-6}
VOLTS.update({"microvolts": 1e-6, "nv": 1e-9})
#: the trial-start marker must map onto the trial's first row within this (s)
START_TOLERANCE_S = 0.005
_NUMERIC = {"float32", "double64", "int8", "int16", "int32", "int64"}


@dataclass(frozen=True)
class Attached:
    """One stream added to the trial file."""

    group: str
    samples: int
    channels: int
    rate_hz: float
    time_span: tuple[float, float]


@dataclass(frozen=True)
class AttachResult:
    attached: tuple[Attached, ...]
    skipped: tuple[str, ...]  #: one line each: a stream not attached and why
    alignment: str


def _info(s: dict[str, Any], key: str, default: str = "") -> str:
    v = s["info"].get(key) or [default]
    return str(v[0] if v[0] is not None else default)


def _channels(s: dict[str, Any]) -> tuple[list[str], list[str]]:
    n = int(_info(s, "channel_count", "0") or 0)
    labels, units = [f"ch{i}" for i in range(n)], ["" for _ in range(n)]
    try:
        chans = s["info"]["desc"][0]["channels"][0]["channel"]
        if len(chans) == n:
            labels = [str((c.get("label") or [labels[i]])[0]) for i, c in enumerate(chans)]
            units = [str((c.get("unit") or [""])[0] or "") for c in chans]
    except (KeyError, IndexError, TypeError, AttributeError):
        pass
    return labels, units


def _xml(value: Any, tag: str) -> str:
    """pyxdf's parsed description (dicts of lists) back as XML text, for ``info_xml``."""
    if isinstance(value, dict):
        inner = "".join(
            _xml(item, k) for k, items in value.items() for item in (items if isinstance(items, list) else [items])
        )
        return f"<{tag}>{inner}</{tag}>"
    return f"<{tag}>{escape('' if value is None else str(value))}</{tag}>"


def _info_xml(s: dict[str, Any]) -> str:
    keep = {
        k: v for k, v in s["info"].items() if k not in ("stream_id", "effective_srate", "segments", "clock_segments")
    }
    return '<?xml version="1.0"?>' + _xml(keep, "info")


def _line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """y = a + b x by least squares; slope 1 through the means for a single distinct x."""
    if x.size < 2 or np.ptp(x) == 0:
        return float(np.mean(y - x)), 1.0
    xm = float(np.mean(x))
    b, a = np.polyfit(x - xm, y, 1)
    return float(a - b * xm), float(b)


def _load(xdf: Path, sync: bool) -> list[dict[str, Any]]:
    import pyxdf

    from exo_cli.untrusted import xdf_problem

    why = xdf_problem(xdf)  # bounded allocation (issue #26): pyxdf allocates what a chunk declares
    if why is not None:
        raise ExoError(f"{xdf}: not a readable XDF file ({why}); not read.", exit_code=2)
    try:
        streams, _ = pyxdf.load_xdf(str(xdf), synchronize_clocks=sync, dejitter_timestamps=False)
    except Exception as err:  # the parser's own error, as one sentence
        raise ExoError(f"{xdf}: not a readable XDF file ({type(err).__name__}: {err}).", exit_code=2) from None
    return list(streams)


def _trial_facts(trial: Path) -> tuple[np.ndarray, np.ndarray, str, float, dict[str, Any]]:
    """(/clock trial time, /clock LSL time, the trial's stream source id, first row's time, emg montage)."""
    from exo_cli.analysis.xdf import trial_clock

    tt, lsl, attrs = trial_clock(trial)
    with h5py.File(trial, "r") as f:
        status = f.attrs.get("status")
        status = status.decode() if isinstance(status, bytes) else status
        if status == STATUS_RUNNING:
            raise TrialFileError(
                f"{trial}: the trial is still being written (status 'running'); attach after it closed."
            )
        t = f.get("signals/time")
        t0 = float(t[0]) if isinstance(t, h5py.Dataset) and t.shape and t.shape[0] else 0.0
        toml = f.attrs.get("protocol_toml", "")
    sid = str(attrs.get("signals_source_id", ""))
    if not sid:
        raise TrialFileError(
            f"{trial}: the trial was not streamed over LSL (no signals_source_id in /clock), "
            "so no recording can be aligned with it."
        )
    return tt, lsl, sid, t0, _montage(toml.decode() if isinstance(toml, bytes) else str(toml))


def _montage(toml_text: str) -> dict[str, Any]:
    """The protocol's [emg] channels by label (design/emg.md "Montage"); {} without one."""
    try:
        chans = tomllib.loads(toml_text).get("emg", {}).get("channels", [])
    except (tomllib.TOMLDecodeError, AttributeError):
        return {}
    return (
        {str(c["label"]): c for c in chans if isinstance(c, dict) and "label" in c} if isinstance(chans, list) else {}
    )


def attach(trial: str | Path, xdf: str | Path, names: Sequence[str] = ()) -> AttachResult:
    """Copy streams of ``xdf`` into ``trial``'s ``/streams`` (module docstring). ``names``: the
    streams to take (their LSL names); none: every numeric stream but the trial's own."""
    trial, xdf = Path(trial), Path(xdf)
    if not trial.is_file():
        raise TrialFileError(f"{trial}: no such trial file.")
    if not xdf.is_file():
        raise ExoError(f"{xdf}: no such XDF file.", exit_code=2)
    tt, lsl, sid, t0, montage = _trial_facts(trial)
    raw, synced = _load(xdf, False), _load(xdf, True)
    by_id = {int(s["info"]["stream_id"]): s for s in synced}
    ours = {sid, sid + "/markers"}
    markers = [s for s in raw if _info(s, "source_id") == sid + "/markers"]
    if not markers or not len(markers[0]["time_stamps"]):
        raise ExoError(
            f"{xdf}: holds no markers of this trial (a stream with source id {sid}/markers), "
            "so it cannot be aligned with it; record the trial's marker stream with LabRecorder.",
            exit_code=2,
        )
    mk_raw = np.asarray(markers[0]["time_stamps"], dtype=np.float64)
    mk_sync = np.asarray(by_id[int(markers[0]["info"]["stream_id"])]["time_stamps"], dtype=np.float64)
    a1, b1 = _line(mk_sync, mk_raw)  # recorder clock -> trial machine's LSL clock
    a2, b2 = _line(lsl, tt)  # trial machine's LSL clock -> trial time

    def on_trial_time(stamps: np.ndarray) -> np.ndarray:
        return np.asarray(a2 + b2 * (a1 + b1 * stamps), dtype=np.float64)

    start = [i for i, v in enumerate(markers[0]["time_series"]) if v and str(v[0]).startswith("trial-start")]
    if start:
        got = float(on_trial_time(mk_sync[start[:1]])[0])
        if abs(got - t0) > START_TOLERANCE_S:
            raise ExoError(
                f"{xdf}: the trial's start marker falls at {got:.4f} s of trial time through {trial}'s /clock, "
                f"not at {t0:.4f} s: the recording and the trial file do not belong together.",
                exit_code=2,
            )
    how = (
        f"the trial's marker stream ({_info(markers[0], 'name')}: {mk_raw.size} markers) onto the trial machine's "
        f"LSL clock, then /clock ({tt.size} pairs) onto trial time"
    )
    wanted = list(dict.fromkeys(names))
    candidates = [s for s in raw if _info(s, "source_id") not in ours]
    if wanted:
        known = [_info(s, "name") for s in raw]
        for n in wanted:
            if known.count(n) == 0:
                raise ExoError(f"{xdf}: holds no stream named {n!r} (it has: {', '.join(known)}).", exit_code=2)
            if known.count(n) > 1:
                raise ExoError(
                    f"{xdf}: holds {known.count(n)} streams named {n!r}; cannot tell which to attach.", exit_code=2
                )
        candidates = [s for s in raw if _info(s, "name") in wanted]
    existing = set(stream_names(trial))
    plans: list[tuple[StreamMeta, np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]] = []
    skipped: list[str] = []
    for s in candidates:
        name = _info(s, "name")
        fmt = _info(s, "channel_format")
        if fmt not in _NUMERIC:
            if wanted:
                raise ExoError(
                    f"{xdf}: stream {name!r} holds {fmt} samples, not numbers; only numeric streams can be attached.",
                    exit_code=2,
                )
            skipped.append(f"{name}: {fmt} samples, not numbers")
            continue
        group = safe_name(name)
        if group in existing or any(p[0].name == group for p in plans):
            raise ExoError(
                f"{trial}: /{GROUP}/{group} exists already: stream {name!r} was attached before "
                "(or recorded with the trial).",
                exit_code=2,
            )
        plans.append(_plan(s, by_id[int(s["info"]["stream_id"])], group, on_trial_time, montage, xdf, how))
    if not plans:
        raise ExoError(
            f"{xdf}: no stream to attach (" + ("; ".join(skipped) or "only the trial's own streams") + ").", exit_code=2
        )
    _write_safely(trial, plans)
    done = tuple(
        Attached(
            meta.name,
            int(tl.size),
            meta.channel_count,
            meta.nominal_rate_hz,
            (float(t[0]), float(t[-1])) if t.size else (0.0, 0.0),
        )
        for meta, _d, tl, t, _o, _x in plans
    )
    return AttachResult(done, tuple(skipped), how)


def _plan(
    raw: dict[str, Any],
    synced: dict[str, Any],
    group: str,
    on_trial_time: Any,
    montage: dict[str, Any],
    xdf: Path,
    how: str,
) -> tuple[StreamMeta, np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    name = _info(raw, "name")
    stype = _info(raw, "type")
    labels, units = _channels(raw)
    series = np.asarray(raw["time_series"])
    c = len(labels)
    tl = np.asarray(raw["time_stamps"], dtype=np.float64)
    if series.size == 0:
        series = np.zeros((0, c))
    if series.ndim != 2 or series.shape[1] != c or series.shape[0] != tl.size:
        raise ExoError(
            f"{xdf}: stream {name!r} has samples of shape {series.shape} for {c} channels and {tl.size} stamps.",
            exit_code=2,
        )
    if not np.all(np.isfinite(tl)) or (tl.size > 1 and np.any(np.diff(tl) < 0)):
        raise ExoError(f"{xdf}: stream {name!r} has time stamps that are not finite or go backwards.", exit_code=2)
    try:
        rate = float(_info(raw, "nominal_srate", "0") or 0)
    except ValueError:
        raise ExoError(f"{xdf}: stream {name!r} has a nominal rate that is not a number.", exit_code=2) from None
    data = series.astype(np.float64)
    stored_units = list(units)
    if stype.upper() == "EMG":
        for j, u in enumerate(units):
            k = VOLTS.get(u.strip().lower())
            if k is not None:
                data[:, j] *= k
                stored_units[j] = "V"
    with np.errstate(all="ignore"):
        data32 = data.astype(np.float32)
    emg: dict[str, Any] = {}
    if stype.upper() == "EMG" and montage and any(lab in montage for lab in labels):
        emg = {
            "muscles": tuple(str(montage.get(lab, {}).get("muscle", "")) for lab in labels),
            "sides": tuple(str(montage.get(lab, {}).get("side", "")) for lab in labels),
            "levels": tuple(str(montage.get(lab, {}).get("level", "")) for lab in labels),
        }
    meta = StreamMeta(
        name=group,
        type=stype,
        source_id=_info(raw, "source_id"),
        nominal_rate_hz=max(rate, 0.0),
        channel_labels=tuple(labels),
        channel_units=tuple(u or "1" for u in stored_units),
        info_xml=_info_xml(raw),
        **emg,
    )
    offsets = np.column_stack(
        [
            np.asarray(raw.get("clock_times", []), dtype=np.float64),
            np.asarray(raw.get("clock_values", []), dtype=np.float64),
        ]
    ).reshape(-1, 2)
    t = on_trial_time(np.asarray(synced["time_stamps"], dtype=np.float64))
    extra = {
        "lsl_name": name,
        "source_units": np.array(units, dtype=h5py.string_dtype()),
        "attached_from": xdf.name,
        "alignment": how,
        "clock_offsets_clock": "the recorder's (LabRecorder) LSL clock; offset = recorder - sender",
    }
    return meta, data32, tl, np.asarray(t, dtype=np.float64), offsets, extra


# --- writing: a verified copy swapped in ---------------------------------------------------


def digest(path: Path) -> dict[str, str]:
    """A hash of every dataset and attribute of an HDF5 file (values, dtype, shape), by path
    (``name@attribute`` for an attribute). Bounded like every reader (issue #26): each dataset
    is checked against what the file can hold and hashed in blocks of rows, never read whole;
    an attribute larger than the file, or a global heap that would hang HDF5, is refused."""
    from exo_cli.untrusted import check_h5_attribute, check_h5_dataset, file_size, h5_blocks, h5_global_heap_problem

    fsize = file_size(path)
    heap = h5_global_heap_problem(path)
    if heap:
        raise TrialFileError(f"{path}: {heap}; not read.")
    out: dict[str, str] = {}

    def attrs(name: str, obj: Any) -> None:
        for key in obj.attrs:
            check_h5_attribute(obj, key, path, fsize, TrialFileError)
            out[f"{name}@{key}"] = _hash([obj.attrs[key]], obj.attrs.get_id(key).dtype, np.shape(obj.attrs[key]))

    def visit(name: str, obj: Any) -> None:
        if isinstance(obj, h5py.Dataset):
            check_h5_dataset(obj, path, name, fsize=fsize)
            out[name] = _hash(h5_blocks(obj), obj.dtype, obj.shape)
        attrs(name, obj)

    with h5py.File(path, "r") as f:
        attrs("", f)
        f.visititems(visit)
    return out


def changed_objects(before: Path, after: Path, added: Sequence[str]) -> list[str]:
    """What differs between two HDF5 files other than the groups ``added`` (and the attributes
    of a ``/streams`` group that ``after`` created): every dataset and attribute compared."""
    a, b = digest(before), digest(after)
    new_streams = not any(k == GROUP or k.startswith(GROUP + "/") or k.startswith(GROUP + "@") for k in a)

    def ours(key: str) -> bool:
        path = key.split("@", 1)[0]
        return any(path == g or path.startswith(g + "/") for g in added) or (new_streams and (path == GROUP))

    return sorted(k for k in set(a) | set(b) if not ours(k) and a.get(k) != b.get(k))


def _hash(blocks: Any, dtype: Any, shape: Any) -> str:
    """sha256 of a value's dtype, shape and contents, fed block by block."""
    h = hashlib.sha256(str(dtype).encode())
    h.update(str(tuple(shape or ())).encode())
    for value in blocks:
        arr = np.asarray(value)
        h.update(repr(arr.tolist()).encode() if arr.dtype.hasobject else np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()


def _write_safely(trial: Path, plans: Sequence[Any]) -> None:
    part = trial.with_name(f".{trial.name}.{os.getpid()}.attach.part")
    need = trial.stat().st_size + sum(p[1].nbytes + p[2].nbytes * 2 for p in plans) + (1 << 20)
    if shutil.disk_usage(trial.parent).free < need:
        raise ExoError(f"{trial.parent}: not enough free disk for a copy of {trial.name} with the streams added.")
    try:
        shutil.copy2(trial, part)
        with h5py.File(part, "r+") as f:
            for meta, data, tl, t, offsets, extra in plans:
                write_stream(f, meta, data, tl, t, offsets, extra_attrs=extra, compressed=True)
        changed = changed_objects(trial, part, [f"{GROUP}/{p[0].name}" for p in plans])
        if changed:
            raise ExoError(f"{trial}: adding the streams would have changed {changed[0]}; nothing was written.")
        for meta, data, _tl, _t, _o, _x in plans:
            back = read_stream(part, meta.name)
            if back.data.shape != data.shape or back.data.tobytes() != data.tobytes():
                raise ExoError(f"{trial}: /{GROUP}/{meta.name} read back different samples; nothing was written.")
        fd = os.open(part, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(part, trial)
    finally:
        part.unlink(missing_ok=True)
