"""Read ``exo-trial/1`` files, refusing anything else with one sentence naming the file and why.

The reader never changes a file: it opens read-only and copies the datasets into memory. A
``running`` file (its writer died) whose datasets' tails cannot all be read back is cut to the
rows every dataset holds readable, with a :class:`TrialFileWarning` saying so, never an error.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from exo_cli.errors import TrialFileError
from exo_cli.trial.schema import (
    REQUIRED_SIGNALS,
    ROOT_ATTRS,
    SCHEMA,
    SCHEMA_NAME,
    SCHEMA_VERSION,
    STATUS_RUNNING,
    STATUSES,
)
from exo_cli.untrusted import (
    MAX_TRIAL_SAMPLES,
    check_h5_dataset,
    file_size,
    h5_dataset_rows,
    h5_global_heap_problem,
)


@dataclass
class Event:
    """One row of ``/events``."""

    time_s: float
    tick: int
    kind: str
    message: str


@dataclass
class Trial:
    """A trial file in memory: root attributes, ``/signals``, ``/truth`` (simulated plant only),
    ``/timing`` (rig) and ``/events``."""

    path: Path
    attrs: dict[str, Any]
    signals: dict[str, np.ndarray]
    truth: dict[str, np.ndarray] | None = None
    timing: dict[str, np.ndarray] | None = None
    timing_attrs: dict[str, Any] = field(default_factory=dict)
    events: list[Event] = field(default_factory=list)
    groups: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: what the reader had to do to read the file (a crashed file cut to its readable rows)
    warnings: list[str] = field(default_factory=list)

    @property
    def status(self) -> str:
        return str(self.attrs["status"])

    @property
    def complete(self) -> bool:
        return self.status != STATUS_RUNNING

    @property
    def n_samples(self) -> int:
        return int(self.signals["time"].shape[0])

    @property
    def config(self) -> dict[str, Any]:
        """The fully resolved configuration the trial ran with (``config_json``)."""
        return dict(json.loads(self.attrs["config_json"]))


def _attr(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.generic):
        return value.item()
    return value


class TrialFileWarning(UserWarning):
    """A trial file was read, but not all of it (a crashed file cut to its readable rows)."""


class _UnwrittenError(TrialFileError):
    """A dataset declares rows whose chunks are not in the file: refused, except in a crashed
    writer's (``running``) file, which is then cut to the rows every dataset holds."""


class _UnequalError(_UnwrittenError):
    """Datasets of one trial of unequal length: refused, except in a crashed writer's file (a
    kill inside a flush that had written some datasets' new length and not the others'), which
    is then cut to the rows every dataset holds."""


#: /signals datasets that hold integers (trial-format.md: cycle int32, phase int8)
INTEGER_SIGNALS = ("cycle", "phase")


def _read_group(
    f: Any, name: str, path: Path, only: Collection[str] | None = None, limit: int | None = None
) -> tuple[dict[str, np.ndarray], dict[str, Any], dict[str, int]]:
    """Read the 1-D datasets of group ``name`` (only those in ``only`` if given; the others are
    checked but not read) and return ``(data, group attrs, length of every dataset)``.

    Uses h5py's low-level dataset handles: a high-level ``Dataset`` object costs about 50 us to
    create, which for a dozen datasets was a sizeable part of reading a whole trial."""
    import h5py

    grp = f[name]
    if not isinstance(grp, h5py.Group):
        raise TrialFileError(f"{path}: '/{name}' is not a group, so this is not an {SCHEMA} file.")
    out: dict[str, np.ndarray] = {}
    lengths: dict[str, int] = {}
    fsize = file_size(path)
    for key in grp:
        try:
            dsid = h5py.h5d.open(grp.id, key.encode())
        except KeyError:
            continue  # a subgroup or a dangling link, not a dataset
        shape = dsid.shape
        if name == "truth" and key == "emg_activation":
            continue  # N_emg x C on the EMG stream's clock (design/emg.md): read by exo_cli.emg
        where = f"/{name}/{key}"
        if len(shape) != 1:
            raise TrialFileError(f"{path}: dataset '{where}' is not one-dimensional.")
        if dsid.dtype.kind not in "iuf" or dsid.dtype.names is not None:  # booleans are not samples either
            raise TrialFileError(f"{path}: dataset '{where}' holds {dsid.dtype} values, not numbers (trial-format.md).")
        if name == "signals" and key in INTEGER_SIGNALS and dsid.dtype.kind not in "biu":
            raise TrialFileError(
                f"{path}: dataset '{where}' holds {dsid.dtype} values, not integers (trial-format.md)."
            )
        lengths[key] = int(shape[0]) if limit is None else min(limit, int(shape[0]))
        if only is not None and key not in only:
            continue
        # bounded allocation (exo_cli.untrusted): refuse what the file cannot really hold
        if limit is None:
            if h5_dataset_rows(dsid) < int(shape[0]):
                try:
                    check_h5_dataset(dsid, path, where, fsize=fsize, max_elements=MAX_TRIAL_SAMPLES)
                except TrialFileError as err:
                    raise _UnwrittenError(str(err)) from None
            check_h5_dataset(dsid, path, where, fsize=fsize, max_elements=MAX_TRIAL_SAMPLES)
        elif lengths[key] > min(h5_dataset_rows(dsid), MAX_TRIAL_SAMPLES):
            check_h5_dataset(dsid, path, where, fsize=fsize, max_elements=MAX_TRIAL_SAMPLES)
        if limit is not None:
            out[key] = grp[key][:limit]
        else:
            arr = np.empty(shape, dtype=dsid.dtype)
            if arr.size:
                dsid.read(h5py.h5s.ALL, h5py.h5s.ALL, arr)
            out[key] = arr
    attrs = {k: _attr(v) for k, v in grp.attrs.items()}
    return out, attrs, lengths


def _check_lengths(lengths: dict[str, int], group: str, path: Path) -> int:
    n = lengths.get("time", next(iter(lengths.values()), 0))
    for key, length in lengths.items():
        if length != n:
            raise _UnequalError(
                f"{path}: dataset '/{group}/{key}' has {length} samples but '/{group}/time' "
                f"has {n}; datasets of unequal length."
            )
    return int(n)


def load_trial(path: str | Path, *, channels: Collection[str] | None = None, truth: bool = True) -> Trial:
    """Load a whole trial file into memory, validating it against ``exo-trial/1``.

    ``channels`` limits which ``/signals`` datasets are read into ``Trial.signals`` (``time`` is
    always read; every required dataset is still checked for presence and length), and
    ``truth=False`` skips ``/truth``: analysis reads only what it uses, which is most of its cost.
    Raises :class:`TrialFileError` with one sentence naming the file and what is wrong.
    """
    path = Path(path)
    if not path.exists():
        raise TrialFileError(f"{path}: no such file.")
    if path.is_dir():
        raise TrialFileError(f"{path}: is a folder, not a trial file.")
    if path.stat().st_size == 0:
        raise TrialFileError(f"{path}: the file is empty.")
    import h5py

    try:
        is_hdf5 = h5py.is_hdf5(path)
    except OSError as err:
        raise TrialFileError(f"{path}: cannot be read ({err.strerror or err}).") from None
    if not is_hdf5:
        raise TrialFileError(f"{path}: not an HDF5 file.")
    heap = h5_global_heap_problem(path)  # its text attributes would hang HDF5 in C code
    if heap is not None:
        raise TrialFileError(f"{path}: {heap}; not read.")
    try:
        f = h5py.File(path, "r", locking=False)
    except OSError as err:
        text = str(err)
        if "truncated" in text:
            reason = "truncated HDF5 file (its writer may have died before the first flush)"
        else:
            reason = f"HDF5 cannot open it ({text.splitlines()[0] if text else 'unknown error'})"
        raise TrialFileError(f"{path}: {reason}.") from None
    try:
        with f:
            try:
                return _load_open(f, path, channels, truth)
            except (OSError, KeyError, ValueError, RuntimeError, _UnwrittenError):
                if _attr(f.attrs.get("status")) != STATUS_RUNNING:
                    raise
            # a crashed file whose last flush left a tail that does not read back
            rows, where, short = _readable_rows(f)
            trial = _load_open(f, path, channels, truth, limit=rows)
    except _UnwrittenError as err:
        raise TrialFileError(str(err)) from None
    except TrialFileError:
        raise
    except (OSError, KeyError, ValueError, RuntimeError, TypeError, IndexError) as err:
        raise TrialFileError(f"{path}: damaged HDF5 content ({err}).") from None
    why = f"'{where}' holds only {rows} samples" if short else f"'{where}' cannot be read back past sample {rows}"
    note = f"{path}: the trial's writer died and {why}; every dataset is cut to its first {rows} samples."
    trial.warnings.append(note)
    warnings.warn(note, TrialFileWarning, stacklevel=2)
    return trial


def _readable_rows(f: Any) -> tuple[int, str, bool]:
    """Rows that every dataset of ``/signals``, ``/truth`` and ``/timing`` reads back (chunk by
    chunk); the dataset with the fewest, and whether it is merely shorter than the others (a kill
    inside a flush that had grown some datasets and not the others) rather than unreadable past
    them."""
    import h5py

    rows: int | None = None
    where = ""
    short = False
    for g in ("signals", "truth", "timing"):
        if g not in f:
            continue
        for ds in f[g].values():
            if not isinstance(ds, h5py.Dataset) or ds.ndim != 1:
                continue
            # only the rows whose chunks are in the file, never more than a trial may hold
            n = min(h5_dataset_rows(ds), MAX_TRIAL_SAMPLES)
            step = int(ds.chunks[0]) if ds.chunks else max(1, n)
            good = 0
            while good < n:
                try:
                    ds[good : min(n, good + step)]
                except (OSError, RuntimeError, ValueError):
                    break
                good = min(n, good + step)
            if rows is None or good < rows:
                rows, where, short = good, ds.name, good == n
    return rows or 0, where, short


def _load_open(
    f: Any, path: Path, channels: Collection[str] | None = None, want_truth: bool = True, limit: int | None = None
) -> Trial:
    attrs = {k: _attr(v) for k, v in f.attrs.items()}
    schema = attrs.get("schema")
    if schema is None:
        raise TrialFileError(f"{path}: an HDF5 file without a 'schema' attribute, not an {SCHEMA} file.")
    name, _, version = str(schema).partition("/")
    if name != SCHEMA_NAME:
        raise TrialFileError(f"{path}: schema {schema!r} is not {SCHEMA}.")
    if version != SCHEMA_VERSION:
        newer = version.isdigit() and int(version) > int(SCHEMA_VERSION)
        what = "a newer schema than this toolkit reads" if newer else "an unknown schema version"
        raise TrialFileError(f"{path}: schema {schema!r} is {what} ({SCHEMA}); upgrade exo-cli.")
    for key in ROOT_ATTRS:
        if key not in attrs:
            raise TrialFileError(f"{path}: root attribute '{key}' is missing.")
    _check_root_types(attrs, path)
    if attrs["status"] not in STATUSES:
        raise TrialFileError(
            f"{path}: root attribute 'status' is '{attrs['status']}', not one of {', '.join(STATUSES)}."
        )
    if "signals" not in f:
        raise TrialFileError(f"{path}: group '/signals' is missing.")
    only = None if channels is None else {"time", *channels}
    signals, _, lengths = _read_group(f, "signals", path, only, limit)
    for key in REQUIRED_SIGNALS:
        if key not in lengths:
            raise TrialFileError(f"{path}: dataset '/signals/{key}' is missing.")
    _check_lengths(lengths, "signals", path)
    trial = Trial(path=path, attrs=attrs, signals=signals)
    if "truth" in f and want_truth:
        truth, _, truth_lengths = _read_group(f, "truth", path, limit=limit)
        n_truth = _check_lengths(truth_lengths, "truth", path) if truth else 0
        if truth and n_truth != trial.n_samples:
            raise _UnequalError(f"{path}: '/truth' has {n_truth} samples but '/signals' has {trial.n_samples}.")
        trial.truth = truth
    if "timing" in f:
        trial.timing, trial.timing_attrs, _ = _read_group(f, "timing", path, limit=limit)
    if "events" in f:
        rows = _read_events(f, path)
        for row in rows:
            trial.events.append(
                Event(
                    time_s=float(row["time"]),
                    tick=int(row["tick"]),
                    kind=_attr(row["kind"]),
                    message=_attr(row["message"]),
                )
            )
    for gname in ("tare", "summary"):
        if gname in f:
            trial.groups[gname] = {k: _attr(v) for k, v in f[gname].attrs.items()}
    return trial


#: the fields of an ``/events`` row (trial-format.md)
EVENT_FIELDS = ("time", "tick", "kind", "message")


def _read_events(f: Any, path: Path) -> Any:
    """``/events`` as a numpy record array, after checking it is a bounded 1-D table with the
    four fields of trial-format.md."""
    import h5py

    ds = f["events"]
    if not isinstance(ds, h5py.Dataset) or ds.ndim != 1:
        raise TrialFileError(f"{path}: '/events' is not a one-dimensional table (trial-format.md).")
    names = ds.dtype.names or ()
    missing = [k for k in EVENT_FIELDS if k not in names]
    if missing:
        raise TrialFileError(f"{path}: dataset '/events' has no field {', '.join(repr(m) for m in missing)}.")
    for key in ("time", "tick"):
        if ds.dtype[key].kind not in "biuf":
            raise TrialFileError(f"{path}: field '{key}' of '/events' holds {ds.dtype[key]} values, not numbers.")
    check_h5_dataset(ds, path, "/events", max_elements=MAX_TRIAL_SAMPLES)
    return ds[()]


#: the highest control rate a trial file may state (the loop runs at 1 kHz; a drive's current loop at 20 kHz)
MAX_RATE_HZ = 1e6
#: root attributes that hold numbers (trial-format.md); the others hold text
NUMERIC_ROOT_ATTRS = ("load_kg", "rate_hz", "seed")


def _check_root_types(attrs: dict[str, Any], path: Path) -> None:
    """Each root attribute of trial-format.md has its type: text, a number, ``rate_hz`` finite
    and positive, ``seed`` an integer, ``config_json`` a JSON object."""
    import math

    for key in ROOT_ATTRS:
        value = attrs[key]
        if key in NUMERIC_ROOT_ATTRS:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise TrialFileError(f"{path}: root attribute '{key}' is {value!r:.60}, not a number.")
            if key == "seed" and not float(value).is_integer():
                raise TrialFileError(f"{path}: root attribute 'seed' is {value!r}, not an integer.")
            if key == "rate_hz" and not (math.isfinite(value) and 0 < value <= MAX_RATE_HZ):
                raise TrialFileError(
                    f"{path}: root attribute 'rate_hz' is {value!r}, not a rate between 0 and {MAX_RATE_HZ:g} Hz."
                )
        elif not isinstance(value, str):
            raise TrialFileError(f"{path}: root attribute '{key}' is {value!r:.60}, not text.")
    try:
        config = json.loads(attrs["config_json"])
    except (ValueError, RecursionError):
        raise TrialFileError(f"{path}: root attribute 'config_json' is not valid JSON.") from None
    if not isinstance(config, dict):
        raise TrialFileError(f"{path}: root attribute 'config_json' is not a JSON object.")
