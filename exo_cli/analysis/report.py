"""Build the ``exo-analysis/1`` document (design/metrics.md "Output") from trial files.

One pass per file: read the six channels the metrics use (:data:`ANALYSIS_CHANNELS`), keep the
samples of complete cycles, compute per-cycle sums with ``np.add.reduceat`` and per-file centred
moments; pooled and per-control-mode values add those up, so pooling is exact (sample by sample
over all files) without holding all samples at once.

Layout: ``schema``, ``pooled`` (tracking, linearity, hysteresis, plus counts), ``files``,
``cycles``, ``problems`` as metrics.md fixes them, and extra keys ``by_mode`` (the same blocks
per ``control_mode``: figures compare closed and open loop), ``warnings`` and ``notes``.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from exo_cli.analysis._common import ANALYSIS_CHANNELS, FloatArray, num
from exo_cli.analysis.bench import BenchFile, analyze_bench, bench_kind, excited_band, pool_bench
from exo_cli.analysis.cycles import complete_cycles, cycle_spans, select_cycles
from exo_cli.analysis.dataframe import stop_tick
from exo_cli.analysis.health import trial_health
from exo_cli.analysis.hysteresis import aggregate_hysteresis, segment_hysteresis
from exo_cli.analysis.linearity import Moments, design_stiffness, linearity_from_fits
from exo_cli.analysis.tracking import TrackingSums, law_sums, segment_tracking
from exo_cli.errors import ExoError, TrialFileError
from exo_cli.untrusted import MAX_ABS_SAMPLE  # counted with the non-finite samples

if TYPE_CHECKING:
    from exo_cli.trial.reader import Trial

SCHEMA = "exo-analysis/1"

#: columns of the per-cycle CSV table (``exo analyze --csv``)
CYCLE_COLUMNS: tuple[str, ...] = (
    "path",
    "control_mode",
    "subject",
    "cycle",
    "samples",
    "duration_s",
    "rmse_n",
    "mae_n",
    "max_abs_error_n",
    "bias_n",
    "peak_ref_n",
    "rmse_pct_peak",
    "rmse_law_n",
    "loop_area_an",
    "max_branch_gap_a",
    "branch_ratio",
    "higher_branch",
)


@dataclass
class PreparedTrial:
    """The samples of a trial's complete cycles, cycle after cycle, ready for the metrics and
    the figures. ``starts[k]`` is where cycle ``cycle_ids[k]`` begins in the arrays."""

    trial: Trial
    path: str
    control_mode: str
    rate_hz: float
    cycle_ids: NDArray[np.int64]
    starts: NDArray[np.intp]
    incomplete_ids: list[int]
    time: FloatArray
    trunk_angle: FloatArray
    force: FloatArray
    force_ref: FloatArray
    motor_current: FloatArray
    design_stiffness_n: float
    stiffness_note: str | None = None
    #: F_r of the impedance law before the minimum tension, where the file has it
    force_ref_law: FloatArray | None = None
    #: complete cycles left out because they hold non-finite samples (:func:`non_finite_cycles`)
    excluded: list[dict[str, Any]] = field(default_factory=list)

    @property
    def stops(self) -> NDArray[np.intp]:
        return np.append(self.starts[1:], self.force.size).astype(np.intp)

    def cycle_slices(self) -> list[slice]:
        """One slice per complete cycle into the arrays."""
        return [slice(int(s), int(e)) for s, e in zip(self.starts, self.stops, strict=True)]


#: the /signals channels whose samples every figure uses: a cycle with a non-finite one is left out
CHECKED_CHANNELS: tuple[str, ...] = ("time", "trunk_angle", "force", "force_ref", "motor_current", "force_ref_law")


def _cycle_index(
    cyc: NDArray[Any], ids: Any, spans: Any
) -> tuple[slice | NDArray[np.intp], NDArray[np.int64], NDArray[np.intp]]:
    """(index into the file's samples, cycle ids, start of each cycle in the indexed arrays)."""
    want = np.isin(spans.ids, np.asarray(ids, dtype=np.int64))
    first, last = spans.first[want], spans.last[want]
    if spans.contiguous and first.size and np.all(first[1:] == last[:-1] + 1):
        # the normal case: complete cycles back to back, one slice (views, no copies)
        return slice(int(first[0]), int(last[-1]) + 1), spans.ids[want], (first - first[0]).astype(np.intp)
    return select_cycles(cyc, ids, spans)


def non_finite_cycles(
    arrays: dict[str, FloatArray], ids: NDArray[np.int64], starts: NDArray[np.intp], sample: Any
) -> list[dict[str, Any]]:
    """Per cycle holding non-finite (NaN, inf) or out-of-range (> :data:`MAX_ABS_SAMPLE`)
    samples: ``{"cycle", "non_finite": [{"dataset", "count", "first_time_s", "first_sample"}]}``.

    ``arrays`` are the checked channels over the cycles' samples, ``starts`` where each cycle
    begins in them, ``sample(i)`` the file's sample index of array index ``i``."""
    n = next(iter(arrays.values())).size if arrays else 0
    if n == 0 or starts.size == 0:
        return []
    stops = np.append(starts[1:], n)
    found: dict[int, list[dict[str, Any]]] = {}
    time = arrays.get("time")
    for name, a in arrays.items():
        nan = np.isnan(a)
        bad = ~np.isfinite(a)
        inf = bad & ~nan
        big = np.abs(np.where(bad, 0.0, a)) > MAX_ABS_SAMPLE
        bad |= big
        if not bad.any():
            continue
        counts = np.add.reduceat(bad.astype(np.intp), starts)
        for k in np.flatnonzero(counts):
            s, e = int(starts[k]), int(stops[k])
            i = s + int(np.argmax(bad[s:e]))
            t = float(time[i]) if time is not None and np.isfinite(time[i]) else None
            found.setdefault(int(ids[k]), []).append(
                {
                    "dataset": f"/signals/{name}",
                    "count": int(counts[k]),
                    "nan": int(np.count_nonzero(nan[s:e])),
                    "inf": int(np.count_nonzero(inf[s:e])),
                    "out_of_range": int(np.count_nonzero(big[s:e])),
                    "first_time_s": t,
                    "first_sample": sample(i),
                }
            )
    return [{"cycle": c, "non_finite": found[c]} for c in sorted(found)]


def prepare_trial(trial: Trial) -> PreparedTrial:
    """Select the samples of the complete cycles of ``trial`` (see :mod:`.cycles` for the rule),
    leaving out the cycles that hold non-finite samples (``PreparedTrial.excluded`` says which,
    with the count and first time per dataset): every figure is then over the same samples."""
    sig = trial.signals
    cyc = sig["cycle"]
    spans = cycle_spans(cyc)
    complete, incomplete = complete_cycles(cyc, trial.status, stop_tick(trial), spans)
    index, ids, starts = _cycle_index(cyc, complete, spans)

    def pick(name: str) -> FloatArray:
        return np.asarray(sig[name], dtype=np.float64)[index]

    checked = {name: pick(name) for name in CHECKED_CHANNELS if name in sig}
    law = checked.get("force_ref_law")
    if law is not None and np.isnan(law).all():
        del checked["force_ref_law"]  # written as NaN: "unknown" (write_trial_file), i.e. absent
    base = index.start if isinstance(index, slice) else 0

    def sample(i: int) -> int:
        return int(base + i) if isinstance(index, slice) else int(index[i])

    excluded = non_finite_cycles(checked, ids, starts, sample)
    if excluded:
        gone = {e["cycle"] for e in excluded}
        index, ids, starts = _cycle_index(cyc, [c for c in ids if int(c) not in gone], spans)
        checked = {name: pick(name) for name in checked}
    stiffness, note = design_stiffness(trial.attrs.get("config_json"))
    return PreparedTrial(
        trial=trial,
        path=str(trial.path),
        control_mode=str(trial.attrs.get("control_mode", "")),
        rate_hz=float(trial.attrs.get("rate_hz", 1000.0) or 1000.0),
        cycle_ids=ids,
        starts=starts,
        incomplete_ids=incomplete,
        time=checked["time"],
        trunk_angle=checked["trunk_angle"],
        force=checked["force"],
        force_ref=checked["force_ref"],
        motor_current=checked["motor_current"],
        design_stiffness_n=stiffness,
        stiffness_note=note,
        force_ref_law=checked.get("force_ref_law"),
        excluded=excluded,
    )


@dataclass
class FileResult:
    """Everything computed from one file (no sample arrays: files are analysed one at a time
    and dropped); pooled values add these up."""

    path: str
    status: str
    control_mode: str
    subject: str
    design_stiffness_n: float
    cycle_ids: list[int]
    cycle_samples: list[int]
    cycle_durations_s: list[float | None]
    tracking: TrackingSums
    cycle_tracking: list[TrackingSums]
    force_moments: Moments
    ref_moments: Moments
    cycle_hysteresis: list[dict[str, Any]]
    health: dict[str, Any] = field(default_factory=dict)
    #: a bench trial's spectra or steps (design/metrics.md "Bench experiments"), else None
    bench: BenchFile | None = None
    #: complete cycles left out for non-finite samples (PreparedTrial.excluded)
    excluded: list[dict[str, Any]] = field(default_factory=list)


#: from this many files on, ``analyze_files`` computes the hysteresis with the compiled numba
#: kernel (same numbers; importing numba costs ~0.4 s, repaid after a few files)
NUMBA_MIN_FILES = 8


def analyze_prepared(p: PreparedTrial, engine: str = "numpy") -> FileResult:
    """Tracking, linearity and hysteresis of one prepared trial (``engine``: see
    :func:`exo_cli.analysis.hysteresis.segment_hysteresis`)."""
    stops = p.stops
    x = np.sin(p.trunk_angle)
    if engine == "numba":  # one compiled pass for the tracking sums and the moments
        from exo_cli.analysis._kernels import tracking_moments

        sub = slice(None, None, 97)  # rough means from a subsample: shifts for the sums
        x0, f0, r0 = (float(np.mean(a[sub])) for a in (x, p.force, p.force_ref))
        cyc, tot = tracking_moments(p.force, p.force_ref, x, p.starts, stops, (x0, f0, r0))
        law = law_sums(p.force, p.force_ref_law, p.starts)
        per_cycle = [
            TrackingSums(int(c[0]), float(c[1]), float(c[2]), float(c[3]), float(c[4]), float(c[5]), *lw)
            for c, lw in zip(cyc, law, strict=True)
        ]
        n = int(x.size)
        force_m = Moments.from_sums(n, tot[0], tot[1], tot[2], tot[3], tot[4], x0, f0)
        ref_m = Moments.from_sums(n, tot[0], tot[1], tot[5], tot[6], tot[7], x0, r0)
    else:
        per_cycle = segment_tracking(p.force, p.force_ref, p.starts, p.force_ref_law)
        force_m, ref_m = Moments.from_shared_x(x, p.force, p.force_ref)
    counts = stops - p.starts
    dt = 1.0 / p.rate_hz
    kind = bench_kind(p.trial.attrs.get("config_json"))
    bench = None
    if kind != "impedance":
        inside = np.isin(np.asarray(p.trial.signals["cycle"]), p.cycle_ids)
        band = excited_band(p.trial.attrs.get("config_json"))
        bench = analyze_bench(kind, p.trial.signals, inside, p.rate_hz, band)
    durations: Any = (p.time[stops - 1] - p.time[p.starts] + dt) if p.starts.size else []
    return FileResult(
        path=p.path,
        status=p.trial.status,
        control_mode=p.control_mode,
        subject=str(p.trial.attrs.get("subject", "")),
        design_stiffness_n=p.design_stiffness_n,
        cycle_ids=[int(i) for i in p.cycle_ids],
        cycle_samples=[int(c) for c in counts],
        cycle_durations_s=[num(d) for d in durations],
        tracking=_sum(per_cycle, TrackingSums()),
        cycle_tracking=per_cycle,
        force_moments=force_m,
        ref_moments=ref_m,
        cycle_hysteresis=segment_hysteresis(p.force, p.motor_current, p.starts, p.rate_hz, engine=engine),
        health=trial_health(p.trial, [int(i) for i in p.cycle_ids], p.incomplete_ids),
        bench=bench,
        excluded=p.excluded,
    )


def _sum(items: Iterable[Any], start: Any) -> Any:
    total = start
    for item in items:
        total = total + item
    return total


def _block(results: Sequence[FileResult]) -> dict[str, Any]:
    """tracking / linearity / hysteresis over the samples and cycles of ``results``."""
    tracking: TrackingSums = _sum((r.tracking for r in results), TrackingSums())
    force_m: Moments = _sum((r.force_moments for r in results), Moments())
    ref_m: Moments = _sum((r.ref_moments for r in results), Moments())
    stiffness = {r.design_stiffness_n for r in results}
    k = stiffness.pop() if len(stiffness) == 1 else float("nan")
    linearity = linearity_from_fits(force_m.fit(), ref_m.fit(), k)
    cycles = [c for r in results for c in r.cycle_hysteresis]
    return {
        "tracking": tracking.metrics(),
        "linearity": linearity,
        "hysteresis": aggregate_hysteresis(cycles),
        "files": len(results),
        "cycles": len(cycles),
        "samples": tracking.n,
        # complete cycles left out of these figures for non-finite samples
        "cycles_excluded": sum(len(r.excluded) for r in results),
    }


def non_finite_summary(excluded: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per dataset over a file's excluded cycles: ``{"dataset", "count", "first_time_s",
    "first_sample", "cycles"}`` (count summed, first time the earliest)."""
    out: dict[str, dict[str, Any]] = {}
    for e in excluded:
        for item in e["non_finite"]:
            d = out.setdefault(
                item["dataset"], {**item, "count": 0, "nan": 0, "inf": 0, "out_of_range": 0, "cycles": []}
            )
            for key in ("count", "nan", "inf", "out_of_range"):
                d[key] += item[key]
            d["cycles"].append(e["cycle"])
            if item["first_sample"] < d["first_sample"]:
                d["first_sample"], d["first_time_s"] = item["first_sample"], item["first_time_s"]
    return list(out.values())


def non_finite_message(path: str, excluded: Sequence[dict[str, Any]], analysed: int) -> str:
    """One sentence: which datasets hold how many non-finite samples from when, which cycles are
    left out, and over how many cycles the figures are."""
    parts = []
    for d in non_finite_summary(excluded):
        when = f"t = {d['first_time_s']:.3f} s" if d["first_time_s"] is not None else f"sample {d['first_sample']}"
        kinds = [f"{d[k]} {w}" for k, w in (("nan", "NaN"), ("inf", "inf"), ("out_of_range", "beyond 1e12")) if d[k]]
        parts.append(f"'{d['dataset']}' has {d['count']} non-finite samples ({', '.join(kinds)}), the first at {when}")
    ids = ", ".join(str(e["cycle"]) for e in excluded)
    what = f"over the other {analysed} cycles" if analysed else "no cycle is left to analyse"
    return (
        f"{path}: {'; '.join(parts)}; cycle{'s' if len(excluded) != 1 else ''} {ids} left out of every figure, {what}."
    )


class _Collector:
    """Analyses trials one at a time and builds the document at the end."""

    def __init__(self, problems: Sequence[dict[str, str]] = (), engine: str = "numpy") -> None:
        self.engine = engine
        self.problems = [dict(p) for p in problems]
        self.warnings: list[dict[str, str]] = []
        self.notes: list[dict[str, str]] = []
        self.results: list[FileResult] = []
        #: complete cycles left out for non-finite samples, every file: {"path", "cycle", "non_finite"}
        self.non_finite: list[dict[str, Any]] = []

    def add(self, trial: Trial) -> None:
        for message in trial.warnings:
            self.warnings.append({"path": str(trial.path), "message": message})
        p = prepare_trial(trial)
        if p.stiffness_note:
            self.notes.append({"path": p.path, "note": p.stiffness_note})
        if p.excluded:
            message = non_finite_message(p.path, p.excluded, int(p.cycle_ids.size))
            self.non_finite.extend({"path": p.path, **e} for e in p.excluded)
            if p.cycle_ids.size:
                self.warnings.append({"path": p.path, "message": message})
        if p.cycle_ids.size == 0:
            if p.excluded:
                self.problems.append({"path": p.path, "reason": message})
                return
            why = f"status '{trial.status}'"
            if p.incomplete_ids:
                why += f", cycle {p.incomplete_ids[-1]} was cut"
            self.problems.append({"path": p.path, "reason": f"{p.path}: no complete cycle to analyse ({why})."})
            return
        if p.incomplete_ids or trial.status != "complete":
            left = ", ".join(str(i) for i in p.incomplete_ids) or "none"
            what = {
                "running": "is still marked 'running' (its writer died)",
                "aborted": f"was aborted ({trial.attrs.get('abort_reason', '') or 'no reason'})",
            }.get(trial.status, f"has status '{trial.status}'")
            self.warnings.append(
                {
                    "path": p.path,
                    "message": f"{p.path} {what}; analysed over its {p.cycle_ids.size} complete "
                    f"cycles (cut cycles left out: {left}).",
                }
            )
        self.results.append(analyze_prepared(p, self.engine))

    def problem(self, path: str | Path, reason: str) -> None:
        self.problems.append({"path": str(path), "reason": reason})

    def document(self) -> dict[str, Any]:
        from exo_cli import __version__

        files = []
        cycles = []
        for r in self.results:
            block = _block([r])
            files.append(
                {
                    "path": r.path,
                    "status": r.status,
                    "complete_cycles": len(r.cycle_ids) + len(r.excluded),
                    "analysed_cycles": len(r.cycle_ids),
                    "non_finite": non_finite_summary(r.excluded),
                    "control_mode": r.control_mode,
                    "subject": r.subject,
                    "tracking": block["tracking"],
                    "linearity": block["linearity"],
                    "hysteresis": block["hysteresis"],
                    "health": r.health,
                    **({"bench": r.bench.summary()} if r.bench is not None else {}),
                }
            )
            for k, cid in enumerate(r.cycle_ids):
                cycles.append(
                    {
                        "path": r.path,
                        "cycle": cid,
                        "control_mode": r.control_mode,
                        "subject": r.subject,
                        "samples": r.cycle_samples[k],
                        "duration_s": r.cycle_durations_s[k],
                        "tracking": r.cycle_tracking[k].metrics(),
                        "hysteresis": r.cycle_hysteresis[k],
                    }
                )
        modes: dict[str, list[FileResult]] = {}
        for r in self.results:
            modes.setdefault(r.control_mode, []).append(r)
        notes = list(self.notes)
        benches = [r.bench for r in self.results if r.bench is not None]
        bench = pool_bench(benches)
        for r in self.results:
            if r.bench is not None and r.bench.problem:
                notes.append({"path": r.path, "note": f"bench: {r.bench.problem}."})
        if bench is not None:
            notes.extend({"path": "", "note": f"bench: {n}."} for n in bench.pop("notes"))
            fr = bench.get("frequency_response") or {}
            decade, bw = fr.get("low_decade_hz"), fr.get("bandwidth_hz")
            if decade and bw and decade[1] > 0.5 * bw:
                low = f"{decade[0]:.3g}-{decade[1]:.3g} Hz"
                notes.append(
                    {
                        "path": "",
                        "note": f"bench: the lowest decade analysed ({low}) reaches above half the bandwidth "
                        f"({bw:.3g} Hz): the low-frequency level includes part of the loop's rise; a lower start "
                        "frequency and a longer record give a cleaner level.",
                    }
                )
            notes.append(
                {
                    "path": "",
                    "note": f"{len(benches)} bench trial(s) (wearer still, prescribed reference): their linearity "
                    "and hysteresis say little; see the bench block.",
                }
            )
        if len({r.design_stiffness_n for r in self.results}) > 1:
            notes.append({"path": "", "note": "the files have different stiffness gains; no pooled slope deviation."})
        return {
            "schema": SCHEMA,
            "software_version": __version__,
            "pooled": _block(self.results),
            "by_mode": {mode: _block(rs) for mode, rs in sorted(modes.items())},
            "files": files,
            "cycles": cycles,
            "bench": bench,
            "problems": self.problems,
            "excluded_cycles": self.non_finite,
            "warnings": self.warnings,
            "notes": notes,
        }


def analyze_trials(
    trials: Sequence[Trial], problems: Sequence[dict[str, str]] = (), *, engine: str = "auto"
) -> dict[str, Any]:
    """The ``exo-analysis/1`` document for loaded trials (``problems``: files that failed to
    load, ``{"path", "reason"}``, carried into the document; ``engine`` as in
    :func:`analyze_files`)."""
    collector = _Collector(problems, _engine(engine, len(trials)))
    for trial in trials:
        collector.add(trial)
    return collector.document()


def expand_paths(items: Iterable[str | Path]) -> list[Path]:
    """Files as given, folders replaced by every ``*.h5`` inside (sorted, not recursive).

    Raises :class:`ExoError` (exit status 2) naming a path that does not exist or a folder
    without ``.h5`` files."""
    out: list[Path] = []
    for item in items:
        path = Path(item)
        if path.is_dir():
            found = sorted(p for p in path.glob("*.h5") if p.is_file())
            if not found:
                raise ExoError(f"{path}: the folder holds no .h5 trial files.", exit_code=2)
            out.extend(found)
        elif path.exists():
            out.append(path)
        else:
            raise ExoError(f"{path}: no such file or folder.", exit_code=2)
    return out


def load_trials(
    paths: Iterable[str | Path],
    *,
    channels: Sequence[str] | None = ANALYSIS_CHANNELS,
    truth: bool = False,
) -> tuple[list[Trial], list[dict[str, str]]]:
    """Load trial files; a file that is not an ``exo-trial/1`` file becomes one problem
    ``{"path", "reason"}`` (one sentence) and the others still load. ``channels``: the /signals
    datasets to read (default: those the analysis and the trial figures use; ``None``: all);
    ``truth``: also read ``/truth``."""
    trials: list[Trial] = []
    problems: list[dict[str, str]] = []
    for path in paths:
        try:
            trials.append(_load_quietly(path, channels, truth))
        except TrialFileError as err:
            problems.append({"path": str(path), "reason": str(err)})
    return trials, problems


def _load_quietly(path: str | Path, channels: Sequence[str] | None, truth: bool) -> Trial:
    """``load_trial`` with its warnings (a crashed file cut to its readable rows) kept in
    ``Trial.warnings`` only: the report carries them (:meth:`Report.add`)."""
    import warnings

    from exo_cli.trial.reader import TrialFileWarning, load_trial

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TrialFileWarning)
        return load_trial(path, channels=channels, truth=truth)


def iter_trials(
    paths: Iterable[str | Path], *, channels: Sequence[str] | None = ANALYSIS_CHANNELS
) -> Iterator[Trial | tuple[Path, str]]:
    """Load trial files one at a time (at most one in memory while the caller works on it).
    Yields a ``Trial``, or ``(path, one-sentence reason)`` for a file that is not an
    ``exo-trial/1`` file. (Reading the next file in a thread was measured slower: h5py holds
    the interpreter lock while it reads.)"""
    for path in paths:
        try:
            yield _load_quietly(path, channels, False)
        except TrialFileError as err:
            yield (Path(path), str(err))


def _engine(engine: str, n_files: int) -> str:
    if engine == "auto":
        engine = "numba" if n_files >= NUMBA_MIN_FILES else "numpy"
    if engine == "numba":
        try:
            import exo_cli.analysis._kernels  # noqa: F401
        except ImportError:  # numba missing or broken: the numpy path gives the same numbers
            return "numpy"
    return engine


def analyze_files(paths: Iterable[str | Path], *, engine: str = "auto") -> dict[str, Any]:
    """The ``exo-analysis/1`` document for trial files and folders (see :func:`expand_paths`);
    bad files are listed in ``problems`` with one sentence each, the others analysed. Files
    are read and analysed one at a time (memory stays flat over many files).

    ``engine``: ``"numpy"``, ``"numba"`` (compiled hysteresis, same numbers) or ``"auto"``
    (numba from :data:`NUMBA_MIN_FILES` files on)."""
    from exo_cli.analysis._alloc import tune_allocator

    tune_allocator()
    files = expand_paths(paths)
    collector = _Collector(engine=_engine(engine, len(files)))
    for item in iter_trials(files):
        if isinstance(item, tuple):
            collector.problem(*item)
        else:
            collector.add(item)
    return collector.document()


def cycle_rows(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """The per-cycle table of a document, one flat dict per cycle (:data:`CYCLE_COLUMNS`)."""
    rows = []
    for c in doc["cycles"]:
        row = {k: c.get(k) for k in ("path", "control_mode", "subject", "cycle", "samples", "duration_s")}
        row.update(c["tracking"])
        row.update(
            {k: c["hysteresis"].get(k) for k in ("loop_area_an", "max_branch_gap_a", "branch_ratio", "higher_branch")}
        )
        rows.append({k: row.get(k) for k in CYCLE_COLUMNS})
    return rows


def cycle_table(doc: dict[str, Any]) -> Any:
    """The per-cycle table as a pandas DataFrame (notebooks)."""
    import pandas as pd

    return pd.DataFrame(cycle_rows(doc), columns=list(CYCLE_COLUMNS))
