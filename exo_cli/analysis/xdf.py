"""XDF recordings (LabRecorder) on a trial's time base.

LabRecorder writes every stream's samples on the clock of the machine that sent them, plus
ClockOffset chunks; pyxdf (``synchronize_clocks=True``) puts them all on the recorder's clock.
That clock is then mapped onto the trial's time in one of two ways, the first that applies:

1. the XDF holds this trial's own stream (its source id is in the trial file's ``/clock``
   attributes): its samples carry their trial time (the ``time`` channel), so a straight line
   through (stamp, trial time) is the map, wherever LabRecorder ran;
2. otherwise, the trial file's ``/clock`` table (``pylsl.local_clock()`` against trial time, at the
   start and every flush): right when LabRecorder ran on the trial's machine, whose LSL clock it is.

Timestamps are not dejittered (pyxdf's ``dejitter_timestamps`` is off): each sample keeps the
time its sender gave it.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from exo_cli.errors import ExoError, TrialFileError
from exo_cli.untrusted import MAX_TRIAL_SAMPLES, check_h5_dataset, check_xdf

if TYPE_CHECKING:  # pandas is imported where a DataFrame is made: `exo analyze` of trial files never needs it
    import pandas as pd


def trial_clock(trial_path: str | Path) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """``/clock`` of a trial file: (trial time s, LSL clock s, attributes)."""
    import h5py

    path = Path(trial_path)
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("schema") != "exo-trial/1":
                raise TrialFileError(f"{path}: not an exo-trial/1 trial file (attribute 'schema').")
            if "clock" not in f or "trial_time" not in f["clock"] or "lsl_time" not in f["clock"]:
                raise TrialFileError(
                    f"{path}: no /clock table (written by run-trial with pylsl installed); "
                    "the trial cannot be aligned with an LSL recording."
                )
            for name in ("clock/trial_time", "clock/lsl_time"):
                if not isinstance(f[name], h5py.Dataset) or f[name].dtype.kind not in "biuf":
                    raise TrialFileError(f"{path}: dataset '/{name}' is not a table of numbers.")
                check_h5_dataset(f[name], path, f"/{name}", max_elements=MAX_TRIAL_SAMPLES)
            tt = np.asarray(f["clock/trial_time"][()], dtype=np.float64).ravel()
            lsl = np.asarray(f["clock/lsl_time"][()], dtype=np.float64).ravel()
            attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f["clock"].attrs.items()}
    except (OSError, KeyError, ValueError, TypeError) as err:
        raise TrialFileError(f"{path}: not a readable HDF5 trial file ({err}).") from None
    if tt.size == 0 or tt.size != lsl.size or not (np.all(np.isfinite(tt)) and np.all(np.isfinite(lsl))):
        raise TrialFileError(f"{path}: /clock is empty, uneven or not finite (trial_time, lsl_time).")
    return tt, lsl, attrs


@contextmanager
def quiet_pyxdf() -> Iterator[None]:
    """pyxdf logs a chopped-off chunk with ``logger.exception``, which Python's last-resort handler
    prints as a traceback; the damage is checked before (:func:`exo_cli.untrusted.check_xdf`)."""
    import logging

    log = logging.getLogger("pyxdf")
    level, propagate = log.level, log.propagate
    log.setLevel(logging.CRITICAL + 1)
    log.propagate = False
    try:
        yield
    finally:
        log.setLevel(level)
        log.propagate = propagate


def _line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """y = a + b x, least squares (slope 1 through the mean when x has a single value)."""
    if x.size < 2 or np.ptp(x) == 0:
        return float(np.mean(y - x)), 1.0
    xm = float(np.mean(x))
    b, a = np.polyfit(x - xm, y, 1)
    return float(a - b * xm), float(b)


def _labels(stream: dict[str, Any]) -> list[str]:
    info = stream["info"]
    n = int(info["channel_count"][0])
    try:
        chans = info["desc"][0]["channels"][0]["channel"]
        labels = [str(c["label"][0]) for c in chans]
        if len(labels) == n:
            return labels
    except (KeyError, IndexError, TypeError):
        pass
    return [f"ch{i}" for i in range(n)]


def _source_id(stream: dict[str, Any]) -> str:
    sid = stream["info"].get("source_id") or [""]
    return str(sid[0] or "")


def xdf_on_trial_time(xdf_path: str | Path, trial_path: str | Path) -> dict[str, pd.DataFrame]:
    """Every stream of an XDF file as a DataFrame on the trial's time base: ``time`` (trial time,
    s), ``recorder_time`` (s) and one column per channel (named by its ``label``), or ``marker``
    for a string stream. ``df.attrs["alignment"]`` says which map was used (module docstring)."""
    import pandas as pd
    import pyxdf

    xdf = Path(xdf_path)
    tt, lsl, attrs = trial_clock(trial_path)
    if not xdf.is_file():
        raise ExoError(f"{xdf}: no such XDF file.")
    check_xdf(xdf)  # every chunk inside the file, every declared sample count within its chunk
    try:
        with quiet_pyxdf(), np.errstate(all="ignore"):  # non-finite stamps are refused just below
            streams, _header = pyxdf.load_xdf(str(xdf), synchronize_clocks=True, dejitter_timestamps=False)
    except Exception as err:  # pyxdf raises what the parser met: one sentence instead
        raise ExoError(f"{xdf}: not a readable XDF file ({type(err).__name__}: {err}).") from None
    for s in streams:
        stamps = np.asarray(s["time_stamps"], dtype=np.float64)
        bad = int(np.count_nonzero(~np.isfinite(stamps)))
        if bad:
            name = str(s["info"]["name"][0])
            raise ExoError(f"{xdf}: stream '{name}' has {bad} non-finite time stamps (NaN or inf); not read.")
    own_id = str(attrs.get("signals_source_id", ""))
    own = [s for s in streams if own_id and _source_id(s) == own_id]
    if own and len(own[0]["time_stamps"]) and "time" in _labels(own[0]):
        s = own[0]
        col = _labels(s).index("time")
        a, b = _line(np.asarray(s["time_stamps"], dtype=np.float64), np.asarray(s["time_series"])[:, col])
        how = f"the trial's own stream {s['info']['name'][0]} (its time channel against its stamps)"
    else:
        a, b = _line(lsl, tt)
        how = "the trial file's /clock table (LabRecorder on the trial's machine)"
    out: dict[str, pd.DataFrame] = {}
    for s in streams:
        name = str(s["info"]["name"][0])
        key = name if name not in out else f"{name}#{s['info'].get('stream_id', len(out))}"
        stamps = np.asarray(s["time_stamps"], dtype=np.float64)
        series = s["time_series"]
        frame: dict[str, Any] = {"time": a + b * stamps, "recorder_time": stamps}
        if isinstance(series, list):  # strings (markers)
            names = _labels(s)
            for j, label in enumerate(names):
                frame["marker" if len(names) == 1 else label] = [row[j] if j < len(row) else "" for row in series]
        else:
            data = np.asarray(series)
            for j, label in enumerate(_labels(s)):
                frame[label if label not in frame else f"{label}_{j}"] = data[:, j] if data.size else []
        df = pd.DataFrame(frame)
        df.attrs["alignment"] = how
        df.attrs["stream_type"] = str(s["info"]["type"][0])
        df.attrs["source_id"] = _source_id(s)
        out[key] = df
    return out
