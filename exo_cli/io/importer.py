"""``exo import``: a MAT or CSV recording becomes an ``exo-trial/1`` file, as its map says
(:mod:`exo_cli.io.mapping`).

Steps: read the mapped columns (:mod:`.sources`); check the time stamps (they must increase, with
no step longer than ``max_step_ticks`` ticks); convert every column to SI; fill NaN runs up to
``max_nan_run`` samples (longer ones are refused); when the steps jitter beyond
``uniform_tolerance``, resample every column onto a uniform grid at the nominal rate (linear
interpolation, numpy; integer columns held from the previous sample) and say so in the file;
estimate the trunk velocity and acceleration when the map gives none (Savitzky-Golay derivative,
scipy.signal); find the cycles from the trunk angle when there is no cycle column
(:mod:`.cycle_detect`). The file is written under a temporary name, read back through the
trial reader and renamed only then: bad input leaves nothing behind.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from exo_cli.errors import OutputExistsError
from exo_cli.io import ImportInputError
from exo_cli.io.cycle_detect import detect_cycles, phase_from_peak
from exo_cli.io.mapping import INTEGER_SIGNALS, TARGET_UNIT, UNITS, ImportMap, load_map, unit_factor
from exo_cli.io.sources import ColumnRef, column_key, read_csv_columns, read_mat_columns, source_format
from exo_cli.trial.schema import REQUIRED_SIGNALS, SIGNALS
from exo_cli.untrusted import MAX_ABS_SAMPLE

#: Savitzky-Golay window for the estimated trunk velocity and acceleration (s); order 3
DERIVATIVE_WINDOW_S = 0.051


@dataclass(frozen=True)
class ImportResult:
    """What ``exo import`` wrote, for its summary line."""

    path: Path
    samples: int
    rate_hz: float
    cycles: int
    resampled: bool
    time_base: str
    source_format: str
    derived: tuple[str, ...]
    missing: tuple[str, ...]


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _fill_nan(values: np.ndarray, t: np.ndarray, max_run: int, path: Path, what: str) -> int:
    """Fill NaN (and inf) runs of at most ``max_run`` samples in place by linear interpolation
    over time; refuse a longer run or a column with no number. Returns the samples filled."""
    bad = ~np.isfinite(values)
    if not bad.any():
        return 0
    idx = np.flatnonzero(bad)
    breaks = np.flatnonzero(np.diff(idx) != 1)
    starts = np.concatenate(([idx[0]], idx[breaks + 1]))
    stops = np.concatenate((idx[breaks], [idx[-1]]))
    lengths = stops - starts + 1
    worst = int(np.argmax(lengths))
    if lengths[worst] > max_run or bad.all():
        s = int(starts[worst])
        raise ImportInputError(
            f"{path}: column {what} has a run of {int(lengths[worst])} NaN samples from data row {s + 1} "
            f"(t = {t[s]:.4f} s); the map allows {max_run} (time.max_nan_run)."
        )
    good = ~bad
    values[bad] = np.interp(t[bad], t[good], values[good])
    return int(bad.sum())


def _time_base(t_raw: np.ndarray, imap: ImportMap, path: Path, what: str) -> tuple[np.ndarray, float, bool, str]:
    """Check the time stamps (s); return ``(time of the trial file, rate_hz, resampled, how)``."""
    tm = imap.time
    if t_raw.size < 2:
        raise ImportInputError(f"{path}: column {what} has {t_raw.size} sample(s); a recording needs many.")
    bad = np.flatnonzero(~np.isfinite(t_raw))
    if bad.size:
        raise ImportInputError(f"{path}: column {what} has no time stamp at data row {int(bad[0]) + 1} (NaN).")
    step = np.diff(t_raw)
    back = np.flatnonzero(step <= 0)
    if back.size:
        i = int(back[0])
        word = "goes backwards" if step[i] < 0 else "repeats"
        raise ImportInputError(
            f"{path}: column {what}: time {word} at data row {i + 2} ({t_raw[i + 1]:.6g} s after {t_raw[i]:.6g} s)."
        )
    median = float(np.median(step))
    rate = tm.rate_hz if tm.rate_hz is not None else 1.0 / median
    tick = 1.0 / rate
    if tm.rate_hz is not None and not 0.5 < median / tick < 1.5:
        raise ImportInputError(
            f"{path}: column {what}: the time stamps step by {median * 1e3:.4g} ms (median), not the "
            f"{tick * 1e3:.4g} ms of time.rate_hz = {tm.rate_hz:g} Hz in the map."
        )
    gaps = np.flatnonzero(step > tm.max_step_ticks * tick)
    if gaps.size:
        i = int(gaps[0])
        raise ImportInputError(
            f"{path}: column {what}: a gap of {step[i] * 1e3:.3f} ms at data row {i + 2} (t = {t_raw[i]:.4f} s), "
            f"longer than {tm.max_step_ticks:g} ticks of {rate:g} Hz (time.max_step_ticks); {gaps.size} such gap(s)."
        )
    t0 = float(t_raw[0])
    jitter = float(np.max(np.abs(step - tick))) / tick
    if jitter <= tm.uniform_tolerance:
        how = f"uniform source time stamps at {rate:g} Hz (steps within {jitter:.2g} of a tick), not resampled"
        return t_raw - t0, float(rate), False, how
    n = int(np.floor((t_raw[-1] - t0) * rate + 1e-9)) + 1
    grid = np.arange(n, dtype=np.float64) * tick
    how = (
        f"resampled from {t_raw.size} source samples with jittery time stamps (steps {step.min() * 1e3:.4g} to "
        f"{step.max() * 1e3:.4g} ms, median {median * 1e3:.4g} ms) onto a uniform {rate:g} Hz grid by linear "
        f"interpolation (integer columns: previous sample)"
    )
    return grid, float(rate), True, how


def _derivative(angle: np.ndarray, rate_hz: float, order: int) -> np.ndarray | None:
    from scipy.signal import savgol_filter

    window = max(5, int(round(DERIVATIVE_WINDOW_S * rate_hz)) | 1)
    if angle.size < window:
        return None
    out: np.ndarray = savgol_filter(angle, window, 3, deriv=order, delta=1.0 / rate_hz, mode="interp")
    return out


def _created_utc(imap: ImportMap, source: Path) -> tuple[str, str]:
    if imap.attrs.created_utc:
        return imap.attrs.created_utc, "the import map (attrs.created_utc)"
    mtime = datetime.fromtimestamp(source.stat().st_mtime, tz=UTC)
    return mtime.isoformat().replace("+00:00", "Z"), "the source file's modification time (the map gives none)"


def import_recording(source: str | Path, map_path: str | Path, out: str | Path, *, force: bool = False) -> ImportResult:
    """Import ``source`` as ``map_path`` says into the trial file ``out`` (module docstring)."""
    from exo_cli import __version__
    from exo_cli.trial.reader import load_trial
    from exo_cli.trial.writer import write_trial_file

    source, out = Path(source), Path(out)
    imap = load_map(map_path)
    if not source.exists():
        raise ImportInputError(f"{source}: no such source file.")
    if source.is_dir():
        raise ImportInputError(f"{source}: is a folder, not a recording.")
    if source.stat().st_size == 0:
        raise ImportInputError(f"{source}: the file is empty.")
    if out.exists() and not force:
        raise OutputExistsError(f"{out}: the file exists; use --force to overwrite it.")
    if out.exists() and out.is_dir():
        raise OutputExistsError(f"{out}: is a folder; give the trial file's name.")
    fmt = source_format(source, imap.source.format)

    refs = [ColumnRef(imap.time.column, imap.time.index, "time")]
    refs += [ColumnRef(s.column, s.index, f"signals.{name}") for name, s in imap.signals.items()]
    units_row: dict[str, str] = {}
    if fmt == "csv":
        sm = imap.source
        raw, units_row = read_csv_columns(
            source, refs, delimiter=sm.delimiter, comment=sm.comment, units_row=sm.units_row
        )
        read_as = "csv"
    else:
        raw, read_as = read_mat_columns(source, refs)

    def what(ref: ColumnRef) -> str:
        idx = f" (index {ref.index})" if ref.index is not None else ""
        return f"'{ref.name}'{idx} ({ref.key})"

    n_raw = raw[column_key(refs[0])].size
    for ref in refs[1:]:
        size = raw[column_key(ref)].size
        if size != n_raw:
            raise ImportInputError(
                f"{source}: column {what(ref)} has {size} samples but the time column '{refs[0].name}' has {n_raw}."
            )
    for ref, unit in ((r, units_row.get(column_key(r))) for r in refs):
        mapped = imap.time.unit if ref.key == "time" else imap.signals[ref.key.split(".", 1)[1]].unit
        if unit is not None and unit != mapped:
            raise ImportInputError(
                f"{source}: column {what(ref)}: its units row says '{unit}' but the map says '{mapped}'."
            )

    t_raw = raw[column_key(refs[0])] * UNITS["s"][imap.time.unit]
    time, rate, resampled, how = _time_base(t_raw, imap, source, what(refs[0]))
    t_src = t_raw - t_raw[0]
    if resampled:
        hold = np.clip(np.searchsorted(t_src, time, side="right") - 1, 0, t_src.size - 1)

    signals: dict[str, np.ndarray] = {"time": time}
    ds_attrs: dict[str, dict[str, Any]] = {"time": {"source_column": imap.time.column, "source_unit": imap.time.unit}}
    for ref in refs[1:]:
        name = ref.key.split(".", 1)[1]
        sm_ = imap.signals[name]
        values = raw[column_key(ref)].copy()
        info: dict[str, Any] = {"source_column": sm_.column, "source_unit": sm_.unit}
        if sm_.index is not None:
            info["source_index"] = sm_.index
        if name in INTEGER_SIGNALS:
            bad = np.flatnonzero(~np.isfinite(values) | (values != np.round(values)))
            if bad.size:
                i = int(bad[0])
                raise ImportInputError(
                    f"{source}: column {what(ref)} must hold whole numbers; "
                    f"data row {i + 1} holds {float(values[i])!r}."
                )
            dtype = next(c.dtype for c in SIGNALS if c.name == name)
            signals[name] = (values[hold] if resampled else values).astype(dtype)
        else:
            filled = _fill_nan(values, t_src, imap.time.max_nan_run, source, what(ref))
            if filled:
                info["nan_filled_samples"] = filled
            factor, conversion = unit_factor(name, sm_.unit, sm_.gain)
            with np.errstate(all="ignore"):  # an overflow becomes inf, refused just below
                values = factor * (values - sm_.offset)
            bad = np.flatnonzero(np.isinf(values) | (np.abs(np.nan_to_num(values)) > MAX_ABS_SAMPLE))
            if bad.size:  # no sensor reads 10^12 SI units: a broken logger's value, which would overflow the maths
                i = int(bad[0])
                raise ImportInputError(
                    f"{source}: column {what(ref)} holds {float(values[i])!r} {TARGET_UNIT[name]} at data row "
                    f"{i + 1}, beyond 1e12 (not a measurement)."
                )
            info["conversion"] = conversion.replace("offset", f"{sm_.offset:.12g}")
            signals[name] = np.interp(time, t_src, values) if resampled else values
        ds_attrs[name] = info

    derived: list[str] = []
    for name, order in (("trunk_velocity", 1), ("trunk_acceleration", 2)):
        if name not in signals:
            est = _derivative(signals["trunk_angle"], rate, order)
            if est is not None:
                signals[name] = est
                derived.append(name)
                window = max(5, int(round(DERIVATIVE_WINDOW_S * rate)) | 1)
                ds_attrs[name] = {
                    "estimated": f"d{'2' if order == 2 else ''}(trunk_angle)/dt{'2' if order == 2 else ''} by exo "
                    f"import: Savitzky-Golay, order 3, {window} samples (not in the source)"
                }

    cyc_ref = next((r for r in refs if r.key == "signals.cycle"), None)
    if cyc_ref is not None:
        if "phase" not in signals:
            signals["phase"] = phase_from_peak(signals["trunk_angle"], signals["cycle"])
            ds_attrs["phase"] = {"estimated": "by exo import: flexion up to each cycle's peak trunk angle"}
        marked = signals["cycle"]
        ids = np.unique(marked[marked >= 0])
        if imap.attrs.status == "aborted":  # a cycle still running at the last sample was cut
            ids = ids[ids != marked[-1]]
        n_cycles = int(ids.size)
        if n_cycles == 0:
            raise ImportInputError(
                f"{source}: column {what(cyc_ref)} marks no whole cycle: the recording is too short for a cycle."
            )
    else:
        assert imap.cycles is not None  # parse_map insists on one or the other
        cm = imap.cycles
        cycle, phase = detect_cycles(
            signals["trunk_angle"], cm.high_rad, cm.low_rad, max(1, int(round(cm.min_duration_s * rate)))
        )
        n_cycles = int(cycle.max()) + 1 if cycle.size else 0
        if n_cycles == 0:
            angle_ref = next(r for r in refs if r.key == "signals.trunk_angle")
            raise ImportInputError(
                f"{source}: column {what(angle_ref)}: no whole cycle (the angle never rises from at most "
                f"{cm.low_rad:g} rad above {cm.high_rad:g} rad and comes back, for at least {cm.min_duration_s:g} s): "
                "the recording is too short for a cycle, or [cycles] does not fit it."
            )
        signals["cycle"], signals["phase"] = cycle, phase
        rule = (
            f"detected by exo import from trunk_angle: above {cm.high_rad:g} rad, back to {cm.low_rad:g} rad "
            f"(hysteresis), at least {cm.min_duration_s:g} s; flexion up to the peak"
        )
        ds_attrs["cycle"] = {"estimated": rule}
        ds_attrs["phase"] = {"estimated": rule}

    n = time.size
    missing = tuple(name for name in REQUIRED_SIGNALS if name not in signals)
    for name in missing:  # the schema's minimum must be there: NaN is "not recorded"
        signals[name] = np.full(n, np.nan)
        ds_attrs[name] = {"estimated": "not in the source recording (NaN)"}

    created, created_from = _created_utc(imap, source)
    controller = {
        k: v
        for k, v in (("stiffness_n", imap.controller.stiffness_n), ("damping_ns", imap.controller.damping_ns))
        if v is not None
    }
    config: dict[str, Any] = {"imported": {"source": source.name, "map": Path(imap.path).name}}
    if controller:
        config["controller"] = {"impedance": controller}
    digest = sha256_of(source)
    attrs: dict[str, Any] = {
        "software_version": __version__,
        "created_utc": created,
        "plant": imap.attrs.plant,
        "subject": imap.attrs.subject,
        "load_kg": float(imap.attrs.load_kg),
        "control_mode": imap.attrs.control_mode,
        "rate_hz": float(rate),
        "protocol_toml": f"# imported by exo import from {source.name}: no protocol file; see import_map\n",
        "config_json": json.dumps(config),
        "seed": -1,
        "imported_from": source.name,
        "imported_sha256": digest,
        "imported_format": read_as,
        "import_map": imap.text,
        "import_map_file": Path(imap.path).name,
        "import_time_base": how,
        "import_resampled": bool(resampled),
        "created_utc_from": created_from,
    }
    if imap.attrs.description:
        attrs["description"] = imap.attrs.description

    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        status = imap.attrs.status
        write_trial_file(tmp, attrs, signals, overwrite=True, status=status, reason=imap.attrs.abort_reason)
        import h5py

        with h5py.File(tmp, "r+") as f:
            for name, info in ds_attrs.items():
                for key, value in info.items():
                    f["signals"][name].attrs[key] = value
            f["signals"].attrs["time_base"] = how
        load_trial(tmp)  # what was written reads back as a trial file
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return ImportResult(
        path=out,
        samples=n,
        rate_hz=float(rate),
        cycles=n_cycles,
        resampled=resampled,
        time_base=how,
        source_format=read_as,
        derived=tuple(derived),
        missing=missing,
    )
