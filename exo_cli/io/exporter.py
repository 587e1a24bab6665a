"""``exo export``: a trial file to MAT, CSV or NWB, for MATLAB users and data archives.

- **MAT** (one file): a struct per group (``signals``, ``truth``, ``timing``), one field per
  dataset (a column vector, its HDF5 dtype), plus ``units`` and ``description`` structs with one
  text field per dataset (``signals.units.force`` is ``'N'``); ``attrs`` (the root attributes),
  ``events`` (``time``, ``tick``, ``kind``, ``message``), the attribute groups (``tare``,
  ``summary``) and ``exo_export`` (where it came from).
  MAT v5 (``scipy.io.savemat``) is what scipy and every MATLAB read; its size fields are 32-bit,
  and MATLAB refuses v5/v7 variables of 2 GB or more, i.e. a ``signals`` struct of about 5 h at
  1 kHz. ``--mat-version auto`` (the default) therefore writes v5 when every struct is under
  2 GB and v7.3 (HDF5 with MATLAB's header and class attributes, written with h5py) otherwise.
- **CSV** (a folder): one file per group (``signals.csv``, ...) with a header of dataset names
  and a row of units, ``events.csv``, and ``attrs.csv`` (name, value; ``tare.NAME`` for the
  attribute groups). Numbers are written with 17 significant digits, so re-importing gives the
  same float64 values.
- **NWB** (one file; ``pip install ".[nwb]"``): pynwb TimeSeries with units (``/signals`` in
  acquisition, ``/truth`` and ``/timing`` in processing modules), the subject (its code only),
  the session start time (``created_utc``), the cycles as the trials table and the events as a
  TimeIntervals table.

External streams (``/streams/<name>``, design/emg.md; exo_cli.trial.streams) go along: in MAT
a ``streams`` struct with one struct per stream (``data`` N x C single in the stream's units,
``time`` trial time, ``time_lsl``, ``clock_offsets``, ``channel_labels``/``channel_units`` and,
for EMG, ``muscles``/``sides``/``levels`` as cells, and the stream's attributes); in NWB an EMG
stream is an ``ElectricalSeries`` (volts) over electrodes that carry each channel's label,
muscle, side and vertebral level (a device per amplifier, an electrode group per muscle and
side), any other stream a ``TimeSeries`` with its unit, both in acquisition, named
``stream_<name>``, on the trial's time. CSV carries ``/signals`` and its companions only.

Outputs are written under a temporary name and renamed when complete.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from exo_cli.errors import ExoError, OutputExistsError

FORMATS = ("mat", "csv", "nwb")
MAT_VERSIONS = ("auto", "5", "7.3")
#: MATLAB's limit on one v5/v7 variable (bytes)
MAT_V5_LIMIT_BYTES = 2**31
GROUPS = ("signals", "truth", "timing")


@dataclass
class TrialTables:
    """A trial file's groups with their units and descriptions, root attributes and events."""

    path: Path
    attrs: dict[str, Any]
    groups: dict[str, dict[str, np.ndarray]]
    units: dict[str, dict[str, str]]
    descriptions: dict[str, dict[str, str]]
    events: list[tuple[float, int, str, str]]
    #: attribute-only groups (``/tare``, ``/summary``): name -> attributes
    meta: dict[str, dict[str, Any]]
    #: ``/streams/<name>`` (exo_cli.trial.streams.StreamData), validated
    streams: dict[str, Any] = dataclasses.field(default_factory=dict)


def read_tables(path: Path) -> TrialTables:
    """Validate ``path`` as a trial file and read every group with its units. The samples are
    the reader's (:func:`~exo_cli.trial.reader.load_trial`: a crashed file cut to the rows every
    dataset reads back); only the units and descriptions are read here."""
    import h5py

    from exo_cli.trial.reader import load_trial

    trial = load_trial(path)
    data = {"signals": trial.signals, "truth": trial.truth, "timing": trial.timing}
    groups: dict[str, dict[str, np.ndarray]] = {}
    units: dict[str, dict[str, str]] = {}
    descriptions: dict[str, dict[str, str]] = {}
    with h5py.File(path, "r", locking=False) as f:
        for g in GROUPS:
            read = data[g]
            if g not in f or read is None:
                continue
            groups[g], units[g], descriptions[g] = {}, {}, {}
            for name, values in read.items():
                ds = f[g].get(name)
                if not isinstance(ds, h5py.Dataset) or values.ndim != 1:
                    continue
                groups[g][name] = values
                units[g][name] = _text(ds.attrs.get("unit", ""))
                descriptions[g][name] = _text(ds.attrs.get("description", ""))
    events = [(e.time_s, e.tick, e.kind, e.message) for e in trial.events]
    meta = {g: {k: _plain_attr(v) for k, v in a.items()} for g, a in trial.groups.items() if g != "streams"}
    from exo_cli.trial.streams import read_stream, stream_names

    streams = {name: read_stream(path, name) for name in stream_names(path)}
    return TrialTables(path, dict(trial.attrs), groups, units, descriptions, events, meta, streams)


def _text(value: Any) -> str:
    return value.decode("utf-8", "replace") if isinstance(value, bytes) else str(value)


def _plain_attr(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    return value


@contextmanager
def _staged(out: Path, force: bool, folder: bool = False) -> Iterator[Path]:
    """A temporary path beside ``out``; renamed to ``out`` when the block succeeds."""
    if out.exists() and not force:
        raise OutputExistsError(f"{out}: exists; use --force to overwrite it.")
    if out.exists() and out.is_dir() != folder:
        kind = "a folder" if out.is_dir() else "a file"
        raise OutputExistsError(f"{out}: is {kind}; give {'a folder' if folder else 'a file name'}.")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    target = tmp if folder else tmp / out.name
    try:
        yield target
        mask = os.umask(0)
        os.umask(mask)
        if folder:
            os.chmod(tmp, 0o777 & ~mask)
            for p in tmp.iterdir():
                os.chmod(p, 0o666 & ~mask)
            if out.exists():
                shutil.rmtree(out)
            os.replace(tmp, out)
        else:
            os.chmod(target, 0o666 & ~mask)
            os.replace(target, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _export_info(t: TrialTables, fmt: str) -> dict[str, Any]:
    from exo_cli import __version__
    from exo_cli.io.importer import sha256_of

    return {
        "source_file": t.path.name,
        "source_sha256": sha256_of(t.path),
        "format": fmt,
        "software_version": __version__,
        "exported_utc": datetime.now(UTC).isoformat().replace("+00:00", "Z"),
        "schema": str(t.attrs.get("schema", "")),
    }


# ----------------------------------------------------------------------------- MAT


def _mat_dict(t: TrialTables) -> dict[str, Any]:
    """The variables of the MAT file (module docstring)."""
    out: dict[str, Any] = {}
    for g, data in t.groups.items():
        struct: dict[str, Any] = {k: np.asarray(v) for k, v in data.items()}
        struct["units"] = dict(t.units[g])
        struct["description"] = dict(t.descriptions[g])
        out[g] = struct
    out["attrs"] = {k: _plain_attr(v) for k, v in t.attrs.items()}
    for g, attrs in t.meta.items():
        out.setdefault(g, dict(attrs))
    if t.streams:
        out["streams"] = {_mat_name(name, out.get("streams", {})): _mat_stream(s) for name, s in t.streams.items()}
    ev = t.events
    out["events"] = {
        "time": np.array([e[0] for e in ev], dtype=np.float64),
        "tick": np.array([e[1] for e in ev], dtype=np.int64),
        "kind": np.array([e[2] for e in ev], dtype=object),
        "message": np.array([e[3] for e in ev], dtype=object),
        "units": {"time": "s", "tick": "1"},
    }
    return out


def _mat_name(name: str, taken: dict[str, Any]) -> str:
    """A MATLAB field name for stream ``name`` (letters, digits, _; starting with a letter)."""
    base = re.sub(r"[^A-Za-z0-9_]", "_", name)
    base = base if base[:1].isalpha() else f"s_{base}"
    out, i = base[:63], 2
    while out in taken:
        out, i = f"{base[:60]}_{i}", i + 1
    return out


def _mat_stream(s: Any) -> dict[str, Any]:
    """One stream as a MAT struct (module docstring)."""
    m = s.meta
    cells = {
        "channel_labels": m.channel_labels,
        "channel_units": m.channel_units,
        **({"muscles": m.muscles, "sides": m.sides, "levels": m.levels} if m.has_montage else {}),
    }
    return {
        "data": np.asarray(s.data, dtype=np.float32),
        "time": s.time,
        "time_lsl": s.time_lsl,
        "clock_offsets": s.clock_offsets,
        **{k: np.array(list(v), dtype=object) for k, v in cells.items()},
        "name": m.name,
        "type": m.type,
        "source_id": m.source_id,
        "nominal_rate_hz": float(m.nominal_rate_hz),
        "gaps": int(s.gaps),
        "samples_expected": int(s.samples_expected),
        "info_xml": m.info_xml,
        "units": {"data": "per channel: channel_units", "time": "s", "time_lsl": "s", "clock_offsets": "s"},
        "description": {
            "data": "samples, N x C, one column per channel",
            "time": "trial time (as signals.time)",
            "time_lsl": "LSL time stamps as received",
            "clock_offsets": "local LSL time, offset from time_correction()",
        },
    }


def _group_bytes(t: TrialTables) -> int:
    per_stream = [s.data.nbytes + s.time.nbytes + s.time_lsl.nbytes for s in t.streams.values()]
    return max([*(sum(v.nbytes for v in d.values()) for d in t.groups.values()), sum(per_stream)], default=0)


def write_mat(t: TrialTables, path: Path, version: str = "auto") -> str:
    """Write the MAT file; returns the version written (``5`` or ``7.3``)."""
    if version not in MAT_VERSIONS:
        raise ExoError(f"--mat-version must be one of {', '.join(MAT_VERSIONS)}, not '{version}'.", exit_code=2)
    big = _group_bytes(t) >= MAT_V5_LIMIT_BYTES
    if version == "5" and big:
        raise ExoError(
            f"{t.path}: a group holds {_group_bytes(t) / 2**30:.1f} GiB, beyond MAT v5's 2 GB per variable; "
            "use --mat-version 7.3 (or auto).",
            exit_code=2,
        )
    chosen = "7.3" if version == "7.3" or (version == "auto" and big) else "5"
    data = _mat_dict(t)
    data["exo_export"] = {**_export_info(t, f"mat-v{chosen}"), "units_note": "SI; per-dataset units in GROUP.units"}
    if chosen == "5":
        import scipy.io

        scipy.io.savemat(path, data, appendmat=False, do_compression=True, oned_as="column", long_field_names=True)
    else:
        from exo_cli.io.mat73 import write_mat73

        write_mat73(path, data)
    return chosen


# ----------------------------------------------------------------------------- CSV


def _csv_cell(v: Any) -> str:
    return repr(float(v)) if isinstance(v, float | np.floating) else str(v)


def write_csv(t: TrialTables, folder: Path) -> list[Path]:
    """One CSV per group (header of names, row of units), events.csv and attrs.csv in ``folder``."""
    import csv

    import pandas as pd

    folder.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for g, data in t.groups.items():
        names = list(data)
        frame = pd.DataFrame({k: data[k] for k in names})
        p = folder / f"{g}.csv"
        with p.open("w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(names)
            w.writerow([t.units[g][k] or "1" for k in names])
            frame.to_csv(fh, header=False, index=False, float_format="%.17g", lineterminator="\n")
        written.append(p)
    p = folder / "events.csv"
    with p.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["time", "tick", "kind", "message"])
        w.writerow(["s", "1", "", ""])
        for e in t.events:
            w.writerow([repr(float(e[0])), e[1], e[2], e[3]])
    written.append(p)
    p = folder / "attrs.csv"
    with p.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["name", "value"])
        for k, v in t.attrs.items():
            w.writerow([k, _csv_cell(_plain_attr(v))])
        for g, attrs in t.meta.items():
            for k, v in attrs.items():
                w.writerow([f"{g}.{k}", _csv_cell(v)])
        for k, v in _export_info(t, "csv").items():
            w.writerow([f"exo_export.{k}", v])
    written.append(p)
    return written


# ----------------------------------------------------------------------------- NWB

NWB_INSTALL = 'pip install "exo-cli[nwb]" (or, in a checkout, pip install ".[nwb]")'


def _pynwb() -> Any:
    try:
        import pynwb
    except ImportError:
        raise ExoError(f"NWB export needs pynwb, which is not installed: {NWB_INSTALL}.", exit_code=2) from None
    return pynwb


def _start_time(t: TrialTables) -> datetime:
    text = str(t.attrs.get("created_utc", ""))
    try:
        start = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise ExoError(
            f"{t.path}: root attribute 'created_utc' is not an ISO 8601 time ('{text}').", exit_code=2
        ) from None
    return start if start.tzinfo is not None else start.replace(tzinfo=UTC)


def _uniform_rate(time: np.ndarray, rate_hz: float) -> bool:
    if time.size < 2 or rate_hz <= 0:
        return False
    return bool(np.max(np.abs(np.diff(time) - 1.0 / rate_hz)) <= 1e-6 / rate_hz)


#: NWB's subject age (ISO 8601 duration or range) when the trial does not say: the paper's
#: subjects were adult volunteers under an IRB-approved protocol (Sec. VI), so "18 years or
#: older" is all that is known; ``exo export --subject-age`` gives the real one
DEFAULT_SUBJECT_AGE = "P18Y/"
SEXES = ("M", "F", "U", "O")
_DURATION = r"P(?!$)(\d+Y)?(\d+M)?(\d+W)?(\d+D)?(T(?=\d)(\d+H)?(\d+M)?(\d+S)?)?"


def check_subject_age(age: str) -> str:
    """``age`` if it is an ISO 8601 duration (``P30Y``) or a range (``P18Y/P65Y``, ``P18Y/``)."""
    import re

    parts = age.split("/")
    ok = len(parts) in (1, 2) and bool(re.fullmatch(_DURATION, parts[0]))
    if len(parts) == 2:
        ok = ok and (parts[1] == "" or bool(re.fullmatch(_DURATION, parts[1])))
    if not ok:
        raise ExoError(
            f"--subject-age must be an ISO 8601 duration such as P30Y, or a range such as P18Y/P65Y or P18Y/, "
            f"not '{age}'.",
            exit_code=2,
        )
    return age


def write_nwb(t: TrialTables, path: Path, subject_age: str = DEFAULT_SUBJECT_AGE, subject_sex: str = "U") -> None:
    """The NWB file (module docstring)."""
    pynwb = _pynwb()
    import uuid

    from hdmf.backends.hdf5.h5_utils import H5DataIO
    from pynwb import NWBHDF5IO, NWBFile, TimeSeries
    from pynwb.epoch import TimeIntervals
    from pynwb.file import Subject

    from exo_cli.io.importer import sha256_of

    digest = sha256_of(t.path)
    mode = str(t.attrs.get("control_mode", ""))
    plant = str(t.attrs.get("plant", ""))
    nwb = NWBFile(
        session_description=(
            f"Stoop-lifting trial with a cable-driven soft back exoskeleton ({mode}, {plant} plant, "
            f"load {t.attrs.get('load_kg')} kg), exported from {t.path.name} (exo-trial/1) by exo-cli."
        ),
        identifier=str(uuid.UUID(digest[:32])),
        session_start_time=_start_time(t),
        session_id=t.path.stem,
        source_script="exo-cli exo export",
        source_script_file_name="exo_cli/io/exporter.py",
        experiment_description="Virtual impedance F = K sin(theta) + B dtheta/dt with a PID force loop (paper eq. 14).",
        keywords=["exoskeleton", "stoop lifting", "Bowden cable", "impedance control"],
    )
    nwb.subject = Subject(
        subject_id=str(t.attrs.get("subject", "")),
        species="Homo sapiens",
        age=subject_age,
        sex=subject_sex,
        description=(
            "subject code only (exo-cli files carry codes, never names)"
            + ("; a simulated subject (exo-cli's plant model)" if plant == "sim" else "")
        ),
    )
    time = np.asarray(t.groups["signals"]["time"], dtype=np.float64)
    rate = float(t.attrs.get("rate_hz", 0.0) or 0.0)
    uniform = _uniform_rate(time, rate)
    timestamps_ref: Any = None
    modules: dict[str, Any] = {}

    def series(g: str, name: str, data: np.ndarray) -> Any:
        nonlocal timestamps_ref
        unit = t.units[g].get(name) or "n.a."
        desc = t.descriptions[g].get(name) or name
        kwargs: dict[str, Any] = {
            "name": name if g == "signals" else f"{g}_{name}",
            "data": H5DataIO(np.asarray(data), compression="gzip"),
            "unit": unit,
            "description": f"{desc} (/{g}/{name}, unit {unit})",
            "comments": f"exo-trial/1 dataset /{g}/{name}",
        }
        if uniform:
            kwargs.update(starting_time=float(time[0]), rate=rate)
        elif timestamps_ref is None:
            kwargs["timestamps"] = H5DataIO(time, compression="gzip")
        else:
            kwargs["timestamps"] = timestamps_ref
        ts = TimeSeries(**kwargs)
        if not uniform and timestamps_ref is None:
            timestamps_ref = ts
        return ts

    for g, data in t.groups.items():
        if data.get("time") is not None and data["time"].size != time.size:
            continue
        for name, values in data.items():
            if name == "time" or values.dtype.kind not in "biuf":
                continue
            ts = series(g, name, values)
            if g == "signals":
                nwb.add_acquisition(ts)
            else:
                if g not in modules:
                    what = {
                        "truth": "the simulated plant's true state (no sensor on a rig gives it)",
                        "timing": "control-loop timing of each tick",
                    }.get(g, g)
                    modules[g] = nwb.create_processing_module(name=g, description=what)
                modules[g].add(ts)

    cycle = np.asarray(t.groups["signals"].get("cycle", np.zeros(0)))
    if cycle.size:
        from exo_cli.analysis.cycles import cycle_spans

        spans = cycle_spans(cycle)
        if spans.ids.size:
            nwb.add_trial_column(name="cycle", description="stoop cycle index (/signals/cycle)")
            dt = 1.0 / rate if rate > 0 else 0.0
            for cid, a, b in zip(spans.ids, spans.first, spans.last, strict=True):
                nwb.add_trial(start_time=float(time[a]), stop_time=float(time[b]) + dt, cycle=int(cid))
    for name, s in t.streams.items():
        nwb.add_acquisition(_nwb_stream(nwb, name, s))
    tick_s = 1.0 / rate if rate > 0 else 1e-3
    if t.events:
        table = TimeIntervals(name="events", description="what the operator should know: stops, dropouts, faults")
        table.add_column(name="tick", description="control tick index")
        table.add_column(name="kind", description="short kind (safety-stop, dropout, drive-fault, interrupt, ...)")
        table.add_column(name="message", description="the message")
        for tm, tick, kind, message in t.events:
            # an event happened during its control tick: the interval is that tick
            table.add_interval(
                start_time=float(tm),
                stop_time=float(tm) + tick_s,
                tick=int(tick),
                kind=kind or "-",
                message=message or "-",
            )
        nwb.add_time_intervals(table)
    del pynwb
    with NWBHDF5IO(str(path), "w") as io:
        io.write(nwb)


def _nwb_stream(nwb: Any, name: str, s: Any) -> Any:
    """``/streams/<name>`` as an NWB series on the trial's time: EMG as an ElectricalSeries over
    electrodes with each channel's label and montage, any other stream a TimeSeries."""
    from hdmf.backends.hdf5.h5_utils import H5DataIO
    from pynwb import TimeSeries
    from pynwb.ecephys import ElectricalSeries

    m = s.meta
    rate = float(m.nominal_rate_hz)
    timing: dict[str, Any] = (
        {"starting_time": float(s.time[0]), "rate": rate}
        if _uniform_rate(s.time, rate)
        else {"timestamps": H5DataIO(np.asarray(s.time, dtype=np.float64), compression="gzip")}
    )
    where = f"/streams/{name} of {s.meta.source_id or 'an LSL stream'}"
    volts = m.type.upper() == "EMG" and all(u == "V" for u in m.channel_units)
    if volts:
        if "label" not in (nwb.electrodes.colnames if nwb.electrodes is not None else ()):
            for col, text in (
                ("label", "channel label (the stream's and the montage's)"),
                ("muscle", "muscle under the electrodes (design/emg.md montage)"),
                ("side", "body side"),
                ("level", "vertebral level"),
                ("stream", "the /streams group the channel belongs to"),
            ):
                nwb.add_electrode_column(name=col, description=text)
        device = nwb.create_device(
            name=f"{name}_amplifier", description=f"surface EMG amplifier ({where}, {rate:g} Hz)"
        )
        first = len(nwb.electrodes) if nwb.electrodes is not None else 0
        groups: dict[str, Any] = {}
        for i, label in enumerate(m.channel_labels):
            muscle = (m.muscles[i] if m.muscles else "") or "unknown"
            side = (m.sides[i] if m.sides else "") or "unknown"
            level = (m.levels[i] if m.levels else "") or ""
            key = f"{name}_{muscle}_{side}".replace(" ", "_")
            if key not in groups:
                groups[key] = nwb.create_electrode_group(
                    name=key, description=f"surface EMG over the {side} {muscle}", location=muscle, device=device
                )
            nwb.add_electrode(
                group=groups[key],
                location=" ".join(x for x in (muscle, side, level) if x and x != "unknown") or "unknown",
                label=label,
                muscle=muscle,
                side=side,
                level=level,
                stream=name,
            )
        region = nwb.create_electrode_table_region(
            region=list(range(first, first + m.channel_count)), description=f"the channels of {where}"
        )
        return ElectricalSeries(
            name=f"stream_{name}",
            data=H5DataIO(np.asarray(s.data, dtype=np.float32), compression="gzip"),
            electrodes=region,
            description=f"surface EMG, {m.channel_count} channels ({', '.join(m.channel_labels)}), {where}",
            comments=f"exo-trial/1 {where}; {s.gaps} gaps, {s.samples} of {s.samples_expected} samples expected",
            **timing,
        )
    units = sorted(set(m.channel_units))
    chans = [f"{a} ({u})" for a, u in zip(m.channel_labels, m.channel_units, strict=True)]
    return TimeSeries(
        name=f"stream_{name}",
        data=H5DataIO(np.asarray(s.data, dtype=np.float32), compression="gzip"),
        unit=units[0] if len(units) == 1 else "n.a.",
        description=f"{m.type or 'LSL'} stream, channels {', '.join(chans)}, {where}",
        comments=f"exo-trial/1 {where}; {s.gaps} gaps",
        **timing,
    )


# ----------------------------------------------------------------------------- the way back


def _toml_str(value: str) -> str:
    import json

    return json.dumps(value)  # a JSON string is a valid TOML basic string


def reimport_map(t: TrialTables, fmt: str) -> str:
    """An import map (exo_cli.io.mapping) that reads this export back with ``exo import``."""
    from exo_cli.analysis.linearity import design_stiffness
    from exo_cli.io.mapping import TARGET_UNIT

    prefix = "signals." if fmt == "mat" else ""
    a = t.attrs
    lines = [
        f"# exo import map for the {fmt.upper()} export of {t.path.name} (written by exo export --with-map)",
        "[source]",
        f'format = "{fmt}"',
    ]
    if fmt == "csv":
        lines.append("units_row = true")
    lines += [
        "",
        "[time]",
        f'column = "{prefix}time"',
        'unit = "s"',
        f"rate_hz = {float(a.get('rate_hz', 1000.0))!r}",
        "",
        "[attrs]",
        f"subject = {_toml_str(str(a.get('subject', '')))}",
        f"load_kg = {float(a.get('load_kg', 0.0))!r}",
        f"control_mode = {_toml_str(str(a.get('control_mode', '')))}",
        f"plant = {_toml_str(str(a.get('plant', 'rig')))}",
        f"created_utc = {_toml_str(str(a.get('created_utc', '')))}",
    ]
    if str(a.get("status", "")) == "aborted":
        lines += ['status = "aborted"', f"abort_reason = {_toml_str(str(a.get('abort_reason', '')))}"]
    stiffness, note = design_stiffness(a.get("config_json"))
    if note is None:
        lines += ["", "[controller]", f"stiffness_n = {stiffness!r}"]
    for name, values in t.groups["signals"].items():
        if name == "time" or name not in TARGET_UNIT:
            continue
        if values.dtype.kind == "f" and values.size and np.isnan(values).all():
            lines += ["", f"# {name}: not recorded (all NaN); exo import writes it as NaN again"]
            continue
        unit = t.units["signals"].get(name) or "1"
        lines += ["", f"[signals.{name}]", f'column = "{prefix}{name}"', f'unit = "{unit}"']
    return "\n".join(lines) + "\n"


def map_path_for(out: Path, fmt: str) -> Path:
    """Where ``--with-map`` puts the map: inside the CSV folder, beside a MAT file."""
    return out / "import_map.toml" if fmt == "csv" else out.with_name(out.stem + ".map.toml")


# ----------------------------------------------------------------------------- entry point


def export_trial(
    trial_path: str | Path,
    fmt: str,
    out: str | Path,
    *,
    force: bool = False,
    mat_version: str = "auto",
    subject_age: str = DEFAULT_SUBJECT_AGE,
    subject_sex: str = "U",
    with_map: bool = False,
) -> tuple[Path, str]:
    """Export ``trial_path`` as ``fmt`` to ``out`` (a file; a folder for CSV). Returns
    ``(out, what was written)``."""
    trial_path, out = Path(trial_path), Path(out)
    if fmt not in FORMATS:
        raise ExoError(f"--format must be one of {', '.join(FORMATS)}, not '{fmt}'.", exit_code=2)
    if fmt == "nwb":
        _pynwb()  # before reading anything: one sentence with the install command
        check_subject_age(subject_age)
        if subject_sex not in SEXES:
            raise ExoError(f"--subject-sex must be one of {', '.join(SEXES)}, not '{subject_sex}'.", exit_code=2)
    tables = read_tables(trial_path)

    def nwb(p: Path) -> str:
        write_nwb(tables, p, subject_age, subject_sex)
        return "NWB"

    writers: dict[str, Callable[[Path], str]] = {
        "mat": lambda p: f"MAT v{write_mat(tables, p, mat_version)}",
        "csv": lambda p: f"{len(write_csv(tables, p))} CSV files",
        "nwb": nwb,
    }
    if with_map and fmt == "nwb":
        raise ExoError("--with-map is for MAT and CSV exports (exo import reads those).", exit_code=2)
    side = map_path_for(out, fmt) if with_map and fmt == "mat" else None
    if side is not None and side.exists() and not force:
        raise OutputExistsError(f"{side}: exists; use --force to overwrite it.")
    with _staged(out, force, folder=fmt == "csv") as target:
        what = writers[fmt](target)
        if with_map:
            text = reimport_map(tables, fmt)
            if side is None:
                (target / "import_map.toml").write_text(text, encoding="utf-8")
            else:
                staged_map = target.with_name(side.name)
                staged_map.write_text(text, encoding="utf-8")
                os.replace(staged_map, side)  # the map first: the data file's rename is the commit
            what += " and its import map"
    return out, what
