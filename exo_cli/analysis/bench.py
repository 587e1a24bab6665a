"""Bench experiments (design/metrics.md "Bench experiments"): pure functions on arrays.

- :func:`frequency_response`: H(f) = P_rF / P_rr from the force reference r to the measured force
  F, Welch cross- and auto-spectra (``scipy.signal.csd`` / ``welch``: Hann window, at least 8
  segments, 50 % overlap), and the coherence; only frequencies with coherence >= 0.8 count.
- :func:`bandwidth_metrics`: ``bandwidth_hz`` (the lowest counted frequency where |H| has fallen
  3 dB below its mean over the lowest decade of counted frequencies; interpolated in log
  frequency between the two counted frequencies around the crossing), ``phase_at_bandwidth_deg``
  (the unwrapped phase there) and ``peak_db`` (the largest |H| below the bandwidth over that
  low-frequency level, in dB; 0 when there is no resonance).
- :func:`find_steps` and :func:`step_metrics`: for each step of size S, ``rise_time_s`` (10 % to
  90 % of S), ``overshoot_pct`` (largest excursion past the new level, % of |S|),
  ``settling_time_s`` (from the step until the force stays within 2 % of |S| of the new level),
  ``steady_state_error_n`` (mean of F - r over the last 20 % of the hold); :func:`pooled_steps`
  their mean and SD (ddof = 1) over steps.

Times of steps are sample counts over the control rate (the protocol clock), so a rig trial's
scheduling jitter in ``time`` does not enter them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from exo_cli.analysis._common import FloatArray, num

#: design/metrics.md: only frequencies with at least this coherence count
MIN_COHERENCE = 0.8
#: design/metrics.md: at least this many Welch segments (50 % overlap)
MIN_SEGMENTS = 8
STEP_METRICS = ("rise_time_s", "overshoot_pct", "settling_time_s", "steady_state_error_n")


@dataclass
class Spectra:
    """Welch spectra of one record (or of several pooled): means over ``segments`` segments."""

    freq_hz: FloatArray
    p_rr: FloatArray
    p_ff: FloatArray
    p_rf: NDArray[np.complex128]
    segments: int
    nperseg: int
    rate_hz: float

    def __add__(self, other: Spectra) -> Spectra:
        """Pool two records' spectra, weighting each by its number of segments."""
        if self.nperseg != other.nperseg or self.rate_hz != other.rate_hz:
            raise ValueError("spectra of different segment lengths cannot be pooled")
        n = self.segments + other.segments
        a, b = self.segments / n, other.segments / n
        return Spectra(
            self.freq_hz,
            a * self.p_rr + b * other.p_rr,
            a * self.p_ff + b * other.p_ff,
            a * self.p_rf + b * other.p_rf,
            n,
            self.nperseg,
            self.rate_hz,
        )


@dataclass
class FrequencyResponse:
    """H(f) from r to F, the coherence, and which frequencies count (coherence >= 0.8, f > 0)."""

    freq_hz: FloatArray
    h: NDArray[np.complex128]
    coherence: FloatArray
    counted: NDArray[np.bool_]
    segments: int
    nperseg: int


def segment_length(n_samples: int, segments: int = MIN_SEGMENTS) -> int:
    """The longest even Welch segment that gives ``segments`` segments at 50 % overlap from
    ``n_samples``: (segments + 1) half-segments fit."""
    return 2 * (int(n_samples) // (segments + 1))


def welch_spectra(r: Any, f: Any, rate_hz: float, nperseg: int | None = None) -> Spectra:
    """Welch auto- and cross-spectra of reference ``r`` and force ``f`` (Hann, 50 % overlap,
    each segment's mean removed). ``nperseg`` defaults to :func:`segment_length`; a shorter
    record than 8 segments of it raises ValueError."""
    from scipy import signal

    r = np.asarray(r, dtype=np.float64)
    f = np.asarray(f, dtype=np.float64)
    if r.shape != f.shape or r.ndim != 1:
        raise ValueError("r and f must be 1-D arrays of one length")
    nperseg = segment_length(r.size) if nperseg is None else int(nperseg)
    if nperseg < 16:
        raise ValueError(f"{r.size} samples are too few for {MIN_SEGMENTS} Welch segments")
    step = nperseg - nperseg // 2
    segments = (r.size - nperseg) // step + 1
    if segments < MIN_SEGMENTS:
        raise ValueError(f"{r.size} samples give {segments} Welch segments of {nperseg}, fewer than {MIN_SEGMENTS}")
    kw: dict[str, Any] = {"fs": rate_hz, "window": "hann", "nperseg": nperseg, "noverlap": nperseg // 2}
    freq, p_rr = signal.welch(r, **kw)
    _, p_ff = signal.welch(f, **kw)
    _, p_rf = signal.csd(r, f, **kw)  # conj(R) F: H1 = P_rF / P_rr
    return Spectra(freq, p_rr, p_ff, np.asarray(p_rf, dtype=np.complex128), segments, nperseg, float(rate_hz))


def response_from_spectra(s: Spectra, band_hz: tuple[float, float] | None = None) -> FrequencyResponse:
    """H1 estimate and coherence |P_rF|^2 / (P_rr P_FF) from (pooled) spectra; with
    ``band_hz`` only frequencies in the excited band count (none outside it was analysed)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        h = s.p_rf / s.p_rr
        coh = np.abs(s.p_rf) ** 2 / (s.p_rr * s.p_ff)
    coh = np.where(np.isfinite(coh), coh, 0.0)
    counted = (coh >= MIN_COHERENCE) & (s.freq_hz > 0) & np.isfinite(h)
    if band_hz is not None:
        counted &= (s.freq_hz >= band_hz[0]) & (s.freq_hz <= band_hz[1])
    return FrequencyResponse(s.freq_hz, h, coh, counted, s.segments, s.nperseg)


def frequency_response(
    r: Any, f: Any, rate_hz: float, nperseg: int | None = None, band_hz: tuple[float, float] | None = None
) -> FrequencyResponse:
    """The closed-loop frequency response from ``r`` to ``f`` (see the module docstring)."""
    return response_from_spectra(welch_spectra(r, f, rate_hz, nperseg), band_hz)


def _interp_log(f0: float, f1: float, y0: float, y1: float, y: float) -> float:
    """The frequency between f0 and f1 (log-linear) where a quantity going y0 -> y1 equals y."""
    if y1 == y0:
        return f1
    a = (y - y0) / (y1 - y0)
    return float(math.exp(math.log(f0) + a * (math.log(f1) - math.log(f0))))


def bandwidth_metrics(fr: FrequencyResponse) -> dict[str, Any]:
    """``bandwidth_hz``, ``phase_at_bandwidth_deg``, ``peak_db`` and what they rest on (the
    low-frequency level and its decade, the counted frequency range). The bandwidth is None
    when |H| never falls 3 dB over the counted frequencies (above the highest one then)."""
    f = fr.freq_hz[fr.counted]
    h = fr.h[fr.counted]
    out: dict[str, Any] = {
        "bandwidth_hz": None,
        "phase_at_bandwidth_deg": None,
        "peak_db": None,
        "peak_hz": None,
        "low_level_db": None,
        "low_decade_hz": None,
        "counted_min_hz": num(f[0]) if f.size else None,
        "counted_max_hz": num(f[-1]) if f.size else None,
        "counted_frequencies": int(f.size),
        "segments": fr.segments,
        "segment_s": None,
        "min_coherence": MIN_COHERENCE,
    }
    if f.size == 0:
        return out
    mag_db = 20 * np.log10(np.abs(h))
    phase = np.unwrap(np.angle(h))
    decade = f <= 10 * f[0]
    level = float(np.mean(np.abs(h[decade])))
    level_db = 20 * math.log10(level)
    rel = mag_db - level_db
    out["segment_s"] = float(1.0 / fr.freq_hz[1]) if fr.freq_hz.size > 1 else None
    out["low_level_db"] = num(level_db)
    out["low_decade_hz"] = [float(f[0]), float(min(10 * f[0], f[decade][-1]))]
    below = np.flatnonzero(rel <= -3.0)
    if below.size:
        i = int(below[0])
        if i == 0:
            bw, ph = float(f[0]), float(phase[0])
        else:
            bw = _interp_log(float(f[i - 1]), float(f[i]), float(rel[i - 1]), float(rel[i]), -3.0)
            a = (math.log(bw) - math.log(f[i - 1])) / (math.log(f[i]) - math.log(f[i - 1]))
            ph = float(phase[i - 1] + a * (phase[i] - phase[i - 1]))
        out["bandwidth_hz"] = num(bw)
        out["phase_at_bandwidth_deg"] = num(math.degrees(ph))
        window = f < bw
    else:
        window = np.ones(f.size, dtype=bool)
    if window.any():
        k = int(np.argmax(np.where(window, rel, -np.inf)))
        out["peak_db"] = num(max(0.0, float(rel[k])))
        out["peak_hz"] = float(f[k]) if rel[k] > 0 else None
    else:
        out["peak_db"] = 0.0
    return out


# --- steps ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Step:
    """One step of the reference: at sample ``start`` from ``before_n`` to ``after_n``, held
    until sample ``end`` (exclusive)."""

    start: int
    end: int
    before_n: float
    after_n: float

    @property
    def size_n(self) -> float:
        return self.after_n - self.before_n


def find_steps(r: Any, inside: Any | None = None, min_step_n: float = 1.0) -> list[Step]:
    """The steps of reference ``r``: samples where it jumps by at least ``min_step_n`` and a
    quarter of its range over ``inside`` in one sample (a ramp moves far less per sample).
    Only jumps at samples where ``inside`` is true count; each hold ends at the next jump or
    where ``inside`` ends."""
    r = np.asarray(r, dtype=np.float64)
    ins = np.ones(r.size, dtype=bool) if inside is None else np.asarray(inside, dtype=bool)
    if r.size < 3 or not ins.any():
        return []
    span = float(np.nanmax(r[ins]) - np.nanmin(r[ins]))
    threshold = max(min_step_n, 0.25 * span)
    jump = np.zeros(r.size, dtype=bool)
    jump[1:] = np.abs(np.diff(r)) >= threshold
    starts = np.flatnonzero(jump & ins)
    steps = []
    for n in range(starts.size):
        first = int(starts[n])
        # the hold runs while inside, up to the next jump
        stop = int(starts[n + 1]) if n + 1 < starts.size else int(r.size)
        out = np.flatnonzero(~ins[first:stop])
        end = first + int(out[0]) if out.size else stop
        if end - first >= 3:
            steps.append(Step(first, end, float(r[first - 1]), float(r[first])))
    return steps


def _first_crossing(z: FloatArray, level: float) -> float | None:
    """Fractional sample index where ``z`` first reaches ``level`` (linear between samples)."""
    idx = np.flatnonzero(z >= level)
    if idx.size == 0:
        return None
    j = int(idx[0])
    if j == 0:
        return 0.0
    z0, z1 = float(z[j - 1]), float(z[j])
    return j - 1 + (level - z0) / (z1 - z0)


def step_metrics(f: Any, step: Step, rate_hz: float) -> dict[str, Any]:
    """The four step metrics of one step of the force ``f`` (the whole trial's array)."""
    y = np.asarray(f, dtype=np.float64)[step.start : step.end]
    size = step.size_n
    z = (y - step.before_n) / size  # 0 before, 1 at the new level, whatever the direction
    t10, t90 = _first_crossing(z, 0.1), _first_crossing(z, 0.9)
    rise = (t90 - t10) / rate_hz if t10 is not None and t90 is not None else None
    overshoot = max(0.0, float(np.max(z)) - 1.0) * 100.0
    err = np.abs(z - 1.0)
    outside = np.flatnonzero(err > 0.02)
    if outside.size == 0:
        settling: float | None = 0.0
    elif outside[-1] == z.size - 1:
        settling = None  # not settled within the hold
    else:
        j = int(outside[-1])
        e0, e1 = float(err[j]), float(err[j + 1])
        settling = (j + (e0 - 0.02) / (e0 - e1)) / rate_hz
    tail = y[int(math.floor(0.8 * y.size)) :]
    return {
        "start_s": step.start / rate_hz,
        "before_n": step.before_n,
        "after_n": step.after_n,
        "size_n": size,
        "hold_s": y.size / rate_hz,
        "rise_time_s": num(rise),
        "overshoot_pct": num(overshoot),
        "settling_time_s": num(settling),
        "steady_state_error_n": num(np.mean(tail - step.after_n)),
    }


def pooled_steps(steps: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Mean and SD (ddof = 1) over steps of each step metric (``<metric>_mean``, ``_sd``);
    a step whose metric is None (never reached 90 %, never settled) is left out of that
    metric and counted in ``<metric>_missing``."""
    out: dict[str, Any] = {"count": len(steps)}
    for key in STEP_METRICS:
        values = np.array([s[key] for s in steps if s.get(key) is not None], dtype=np.float64)
        out[f"{key}_mean"] = num(values.mean()) if values.size else None
        out[f"{key}_sd"] = num(values.std(ddof=1)) if values.size > 1 else None
        out[f"{key}_missing"] = len(steps) - int(values.size)
    return out


# --- trial files ------------------------------------------------------------------------------
def bench_reference(config_json: str | dict[str, Any] | None) -> dict[str, Any]:
    """The ``controller.reference`` table of a trial's resolved config (``{}`` when absent)."""
    import json

    try:
        config = json.loads(config_json) if isinstance(config_json, str) else config_json
    except (TypeError, ValueError):
        return {}
    node: Any = config
    for key in ("protocol", "controller", "reference"):
        node = node.get(key) if isinstance(node, dict) else None
    return node if isinstance(node, dict) else {}


def bench_kind(config_json: str | dict[str, Any] | None) -> str:
    """The reference kind of a trial from its resolved config (``controller.reference.kind``
    of the protocol): ``impedance`` for stoop trials and files older than bench experiments."""
    kind = bench_reference(config_json).get("kind")
    return kind if isinstance(kind, str) and kind in ("chirp", "multisine", "steps") else "impedance"


def excited_band(config_json: str | dict[str, Any] | None) -> tuple[float, float] | None:
    """(f_start_hz, f_stop_hz) of a chirp or multisine trial, None when not given."""
    ref = bench_reference(config_json)
    try:
        return float(ref["f_start_hz"]), float(ref["f_stop_hz"])
    except (KeyError, TypeError, ValueError):
        return None


@dataclass
class BenchFile:
    """What one bench trial contributes: its spectra (chirp, multisine) or its steps."""

    kind: str
    spectra: Spectra | None
    steps: list[dict[str, Any]]
    problem: str | None = None
    band_hz: tuple[float, float] | None = None

    def summary(self) -> dict[str, Any]:
        """The file's ``bench`` block (same layout as the pooled one)."""
        fr = None
        if self.spectra is not None:
            fr = bandwidth_metrics(response_from_spectra(self.spectra, self.band_hz))
        return {
            "kind": self.kind,
            "frequency_response": fr,
            "steps": {**pooled_steps(self.steps), "steps": self.steps} if self.kind == "steps" else None,
            "problem": self.problem,
        }


def analyze_bench(
    kind: str, signals: dict[str, Any], inside: Any, rate_hz: float, band_hz: tuple[float, float] | None = None
) -> BenchFile:
    """The bench metrics of one trial: ``signals`` its whole /signals, ``inside`` the samples of
    its complete cycles (the excitation window), ``band_hz`` the excited band."""
    ins = np.asarray(inside, dtype=bool)
    r = np.asarray(signals["force_ref"], dtype=np.float64)
    f = np.asarray(signals["force"], dtype=np.float64)
    if kind == "steps":
        steps = [step_metrics(f, s, rate_hz) for s in find_steps(r, ins)]
        return BenchFile(kind, None, steps, None if steps else "no step in the complete cycles")
    idx = np.flatnonzero(ins)
    if idx.size == 0:
        return BenchFile(kind, None, [], "no complete cycle")
    if idx[-1] - idx[0] + 1 != idx.size:  # cut cycles in between: the longest contiguous run
        breaks = np.flatnonzero(np.diff(idx) != 1)
        edges = np.concatenate(([0], breaks + 1, [idx.size]))
        k = int(np.argmax(np.diff(edges)))
        idx = idx[edges[k] : edges[k + 1]]
    window = slice(int(idx[0]), int(idx[-1]) + 1)
    try:
        spectra = welch_spectra(r[window], f[window], rate_hz)
    except ValueError as err:
        return BenchFile(kind, None, [], str(err))
    return BenchFile(kind, spectra, [], band_hz=band_hz)


def pooled_response(files: Sequence[BenchFile]) -> tuple[FrequencyResponse | None, list[str]]:
    """The frequency response pooled over every segment of every file with spectra (those of
    the most common segment length; a note says how many others were left out), and notes."""
    notes: list[str] = []
    spectra = [b.spectra for b in files if b.spectra is not None]
    if not spectra:
        return None, notes
    lengths = [s.nperseg for s in spectra]
    common = max(set(lengths), key=lengths.count)
    pooled: Spectra | None = None
    for s in spectra:
        if s.nperseg == common:
            pooled = s if pooled is None else pooled + s
    if len(set(lengths)) > 1:
        notes.append(
            f"{lengths.count(common)} of {len(spectra)} frequency-response files pooled (the others have "
            "another record length)"
        )
    assert pooled is not None
    bands = [b.band_hz for b in files if b.spectra is not None and b.band_hz is not None]
    band = (min(b[0] for b in bands), max(b[1] for b in bands)) if bands else None
    return response_from_spectra(pooled, band), notes


def pool_bench(files: Sequence[BenchFile]) -> dict[str, Any] | None:
    """The pooled ``bench`` block: the frequency response of :func:`pooled_response`, steps
    pooled over all steps of all files. None when no file is a bench trial."""
    if not files:
        return None
    fr, notes = pooled_response(files)
    steps = [s for b in files for s in b.steps]
    step_block = pooled_steps(steps) if any(b.kind == "steps" for b in files) else None
    return {
        "frequency_response": bandwidth_metrics(fr) if fr is not None else None,
        "steps": step_block,
        "files": len(files),
        "notes": notes,
    }
