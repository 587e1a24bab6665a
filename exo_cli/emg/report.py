"""EMG in ``exo analyze`` (design/emg.md "Processing"; design/metrics.md "EMG").

:func:`file_emg` analyses the EMG stream of one trial file: envelope, %MVC (or uV), outcomes
per cycle, channel and phase, mean and SD over cycles, channel quality. :func:`mvc_reference`
builds a subject's reference from MVC trial files; :func:`mvc_beside` finds them beside a trial:
**beside** means in the same folder, ``*.h5`` trial files whose root ``subject`` is the trial's,
whose protocol kind is ``mvc`` (``config_json["protocol"]["kind"]``), that are ``complete``,
recorded on the same plant (``sim`` or ``rig``) and, for the simulated plant, with the same seed
(its electrode gains are drawn by the seed); every such file's efforts count. :func:`attach_emg`
adds the EMG blocks to an ``exo-analysis/1`` document, :func:`compare_emg` the measured and the
predicted reductions of an assisted against an unassisted trial.
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from exo_cli.emg import outcomes as O
from exo_cli.emg.predict import predicted_from_trial
from exo_cli.emg.process import envelope
from exo_cli.emg.process import mvc_reference as _reference
from exo_cli.emg.quality import channel_quality
from exo_cli.errors import ExoError, TrialFileError
from exo_cli.trial.streams import StreamData, read_stream, stream_names

MVC_ACTIVATION = "truth/emg_activation"


def emg_stream_name(path: str | Path) -> str | None:
    """The EMG stream of a trial file: ``/streams/emg``, else the first stream of type EMG."""
    import h5py

    names = stream_names(path)
    if "emg" in names:
        return "emg"
    with h5py.File(path, "r") as f:
        for n in names:
            t = f["streams"][n].attrs.get("type", "")
            if (t.decode() if isinstance(t, bytes) else str(t)).lower() == "emg":
                return n
    return None


def protocol_kind(attrs: dict[str, Any]) -> str:
    """A trial file's protocol kind (``trial`` when the file predates kinds)."""
    try:
        kind = json.loads(attrs.get("config_json") or "{}").get("protocol", {}).get("kind")
        if kind:
            return str(kind)
    except (ValueError, AttributeError):
        pass
    try:
        return str(tomllib.loads(str(attrs.get("protocol_toml", ""))).get("kind", "trial"))
    except tomllib.TOMLDecodeError:
        return "trial"


@dataclass
class Recording:
    """A trial file's EMG with the ticks' cycle and phase, ready for the outcomes."""

    path: str
    attrs: dict[str, Any]
    stream: StreamData
    fs_hz: float
    env: np.ndarray  #: (N, C) volts
    cycle: np.ndarray  #: (N,) each EMG sample's cycle, -1 outside
    phase: np.ndarray
    nonfinite: np.ndarray  #: (C,) samples that were not finite (filled with 0)

    @property
    def labels(self) -> tuple[str, ...]:
        return self.stream.meta.channel_labels


def load_recording(path: str | Path, name: str | None = None) -> Recording | None:
    """The EMG of one trial file (None: the file has no EMG stream)."""
    from exo_cli.trial.reader import load_trial

    name = name or emg_stream_name(path)
    if name is None:
        return None
    trial = load_trial(path, channels=("time", "cycle", "phase"), truth=False)
    s = read_stream(path, name)
    fs = float(s.meta.nominal_rate_hz)
    if fs <= 0:
        raise TrialFileError(f"{path}: /streams/{name} has no nominal rate, so no EMG filter can be designed.")
    raw = np.asarray(s.data, dtype=float)
    bad = ~np.isfinite(raw)
    raw[bad] = 0.0
    env = envelope(raw, fs) if raw.shape[0] else raw
    rate = float(trial.attrs.get("rate_hz", 1000.0) or 1000.0)
    idx = O.map_to_ticks(s.time, trial.signals["time"], rate)
    cyc = np.where(idx >= 0, trial.signals["cycle"][np.maximum(idx, 0)], -1)
    ph = np.where(idx >= 0, trial.signals["phase"][np.maximum(idx, 0)], -1)
    return Recording(str(path), dict(trial.attrs), s, fs, env, cyc, ph, bad.sum(axis=0))


@dataclass
class MvcReference:
    paths: list[str]
    subject: str
    reference_v: dict[str, float]  #: label -> the highest 0.5 s moving mean of the envelope (V)
    notes: list[str] = field(default_factory=list)


def mvc_reference(paths: Sequence[str | Path], subject: str, labels: Sequence[str]) -> MvcReference:
    """The reference of every channel of ``labels`` from the MVC files ``paths`` (all their
    efforts: phase 0 of their cycles); one sentence, exit status 2, for a file of another
    subject, not of kind mvc, without EMG or without one of the channels."""
    per: dict[str, list[float]] = {label: [] for label in labels}
    for p in paths:
        rec = _mvc_recording(p)
        if str(rec.attrs.get("subject", "")) != subject:
            raise ExoError(
                f"{p}: an MVC file of subject '{rec.attrs.get('subject', '')}', "
                f"not of the trial's subject '{subject}'.",
                exit_code=2,
            )
        missing = [x for x in labels if x not in rec.labels]
        if missing:
            raise ExoError(
                f"{p}: the MVC file lacks the channel(s) {', '.join(missing)} of the trial's EMG.", exit_code=2
            )
        ids = sorted({int(c) for c in rec.cycle if c >= 0})
        efforts = [rec.env[(rec.cycle == k) & (rec.phase == 0)] for k in ids]
        efforts = [e for e in efforts if e.shape[0]]
        if not efforts:
            raise ExoError(f"{p}: the MVC file holds no effort (no samples in phase 0 of a cycle).", exit_code=2)
        ref = _reference(efforts, rec.fs_hz)
        for label in labels:
            per[label].append(float(ref[rec.labels.index(label)]))
    out = {label: max(v) for label, v in per.items()}
    zero = [k for k, v in out.items() if not v > 0]
    if zero:
        raise ExoError(f"{paths[0]}: the MVC reference of channel(s) {', '.join(zero)} is zero.", exit_code=2)
    return MvcReference([str(p) for p in paths], subject, out)


def _mvc_recording(path: str | Path) -> Recording:
    p = Path(path)
    try:
        rec = load_recording(p)
    except TrialFileError as err:
        raise ExoError(str(err), exit_code=2) from None
    if rec is None:
        raise ExoError(f"{p}: the MVC file has no EMG stream (/streams).", exit_code=2)
    kind = protocol_kind(rec.attrs)
    if kind != "mvc":
        raise ExoError(f"{p}: not an MVC trial (its protocol kind is '{kind}', not 'mvc').", exit_code=2)
    return rec


def mvc_beside(path: str | Path) -> list[Path]:
    """The MVC files beside a trial file (module docstring's definition of "beside")."""
    import h5py

    p = Path(path)
    with h5py.File(p, "r") as f:
        me = {k: f.attrs.get(k) for k in ("subject", "plant", "seed")}
    found = []
    for q in sorted(p.parent.glob("*.h5")):
        if q.resolve() == p.resolve():
            continue
        try:
            with h5py.File(q, "r") as g:
                attrs = {
                    k: g.attrs.get(k) for k in ("subject", "plant", "seed", "status", "config_json", "protocol_toml")
                }
        except OSError:
            continue
        same = all(_text(attrs[k]) == _text(me[k]) for k in ("subject", "plant"))
        if _text(me["plant"]) == "sim":
            same = same and _text(attrs["seed"]) == _text(me["seed"])
        if same and _text(attrs["status"]) == "complete" and protocol_kind(attrs) == "mvc":
            found.append(q)
    return found


def _text(v: Any) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def file_emg(
    rec: Recording, cycle_ids: Sequence[int], mvc: MvcReference | None
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(the file's EMG block, the per-cycle blocks) of a recording."""
    labels = rec.labels
    norm = mvc is not None
    env = rec.env
    if mvc is not None:
        ref = np.array([mvc.reference_v[x] for x in labels])
        env = 100.0 * env / ref
    else:
        env = env * 1e6
    per = O.cycle_outcomes(env, rec.fs_hz, rec.cycle, rec.phase, cycle_ids, labels, norm)
    quality = channel_quality(
        rec.stream.data, rec.env, rec.fs_hz, labels, rec.stream.gaps, rec.nonfinite, rec.stream.clock_offsets
    )
    block = {
        "stream": rec.stream.meta.name,
        "unit": "%MVC" if norm else "uV",
        "normalised": norm,
        "mvc": None
        if mvc is None
        else {"paths": mvc.paths, "reference_uv": {k: v * 1e6 for k, v in mvc.reference_v.items()}},
        "channels": {
            label: {
                "muscle": (rec.stream.meta.muscles or ("",) * len(labels))[c],
                "side": (rec.stream.meta.sides or ("",) * len(labels))[c],
                "level": (rec.stream.meta.levels or ("",) * len(labels))[c],
                "quality": quality[label],
            }
            for c, label in enumerate(labels)
        },
        "outcomes": O.summarise(per),
    }
    return block, per


def attach_emg(doc: dict[str, Any], mvc: Sequence[str | Path] | None = None) -> None:
    """Add ``emg`` to every file and cycle of ``doc`` that has an EMG stream, ``pooled.emg`` when
    they are all of one subject (and one unit), and notes saying what was normalised how.
    ``mvc``: MVC files to normalise by (else those beside each trial; else uV). Raises
    :class:`ExoError` (exit status 2) for an MVC file that does not fit a trial."""
    by_path: dict[str, list[dict[str, Any]]] = {}
    for c in doc["cycles"]:
        by_path.setdefault(c["path"], []).append(c)
    pooled: list[tuple[str, str, dict[str, Any]]] = []  # (subject, unit, per-cycle block)
    for f in doc["files"]:
        rec = load_recording(f["path"])
        if rec is None:
            continue
        subject = str(rec.attrs.get("subject", ""))
        ref = None
        used = list(mvc) if mvc else mvc_beside(f["path"])
        if used:
            ref = mvc_reference(used, subject, rec.labels)
        cycles = by_path.get(f["path"], [])
        block, per = file_emg(rec, [c["cycle"] for c in cycles], ref)
        f["emg"] = block
        for c, p in zip(cycles, per, strict=True):
            c["emg"] = p
            pooled.append((subject, block["unit"], p))
        if ref is None:
            doc["notes"].append(
                {
                    "path": f["path"],
                    "note": "EMG outcomes in uV: no MVC file given (--mvc) or found beside the trial, so no %MVC.",
                }
            )
        bad = [k for k, ch in block["channels"].items() if not ch["quality"]["ok"]]
        if bad:
            doc["notes"].append(
                {"path": f["path"], "note": f"EMG channel quality flags raised on {', '.join(bad)} (see emg.channels)."}
            )
    if pooled:
        subjects, units = {s for s, _, _ in pooled}, {u for _, u, _ in pooled}
        labels = [set(p) for _, _, p in pooled]
        if len(subjects) == 1 and len(units) == 1 and all(x == labels[0] for x in labels):
            doc["pooled"]["emg"] = {
                "subject": subjects.pop(),
                "unit": units.pop(),
                "cycles": len(pooled),
                "outcomes": O.summarise([p for _, _, p in pooled]),
            }
        else:
            doc["notes"].append(
                {"path": "", "note": "EMG not pooled: the files are of more than one subject, unit or montage."}
            )


def compare_emg(
    assisted: str | Path, unassisted: str | Path, mvc: Sequence[str | Path] | None = None
) -> dict[str, Any]:
    """The measured reduction of each EMG outcome of ``assisted`` against ``unassisted`` (the
    file means over their complete cycles), the model's predicted reduction (:mod:`.predict`,
    from the assisted file's recorded angle, load and force), and, for simulated files, the
    truth's activation reduction; per channel and phase. Same subject required."""
    from exo_cli.analysis.cycles import complete_cycles
    from exo_cli.analysis.dataframe import stop_tick
    from exo_cli.trial.reader import load_trial

    blocks = []
    for p in (assisted, unassisted):
        rec = load_recording(p)
        if rec is None:
            raise ExoError(f"{p}: no EMG stream to compare.", exit_code=2)
        trial = load_trial(p, channels=("time", "trunk_angle", "force", "cycle", "phase"), truth=False)
        ids, _ = complete_cycles(trial.signals["cycle"], trial.status, stop_tick(trial))
        subject = str(rec.attrs.get("subject", ""))
        used = list(mvc) if mvc else mvc_beside(p)
        ref = mvc_reference(used, subject, rec.labels) if used else None
        block, per = file_emg(rec, ids, ref)
        blocks.append((rec, trial, ids, block, per))
    (ra, ta, ida, ba, _), (ru, _tu, idu, bu, _) = blocks
    sa, su = str(ra.attrs.get("subject", "")), str(ru.attrs.get("subject", ""))
    if sa != su:
        raise ExoError(f"{unassisted}: subject '{su}', not the assisted trial's subject '{sa}'.", exit_code=2)
    if ba["unit"] != bu["unit"]:
        raise ExoError(f"{unassisted}: its EMG is in {bu['unit']}, the assisted trial's in {ba['unit']}.", exit_code=2)
    labels = [x for x in ra.labels if x in ru.labels]
    pred = predicted_from_trial(ta, ida)
    truth_a, truth_u = _truth_means(ra, ida), _truth_means(ru, idu)
    mean_key = "mean_pct_mvc" if ba["normalised"] else "mean_uv"
    channels: dict[str, Any] = {}
    for label in labels:
        channels[label] = {}
        for phase, _ in O.PHASES:
            a = ba["outcomes"][label][phase][mean_key]["mean"]
            u = bu["outcomes"][label][phase][mean_key]["mean"]
            row = {
                f"assisted_{mean_key}": a,
                f"unassisted_{mean_key}": u,
                "measured_reduction_pct": O.reduction_pct(a, u),
                "predicted_reduction_pct": pred["file"][phase]["reduction_pct"],
            }
            if truth_a is not None and truth_u is not None:
                row["truth_activation_reduction_pct"] = O.reduction_pct(truth_a[label][phase], truth_u[label][phase])
            channels[label][phase] = row
    return {
        "assisted": str(assisted),
        "unassisted": str(unassisted),
        "subject": sa,
        "unit": ba["unit"],
        "outcome": mean_key,
        "predicted": pred,
        "channels": channels,
    }


def _truth_means(rec: Recording, ids: Sequence[int]) -> dict[str, dict[str, float]] | None:
    """Mean of ``/truth/emg_activation`` per channel and phase over the cycles ``ids``."""
    import h5py

    with h5py.File(rec.path, "r") as f:
        ds = f.get(MVC_ACTIVATION)
        if not isinstance(ds, h5py.Dataset) or ds.shape != rec.stream.data.shape:
            return None
        act = np.asarray(ds[()], dtype=float)
    inside = np.isin(rec.cycle, list(ids))
    out: dict[str, dict[str, float]] = {}
    for c, label in enumerate(rec.labels):
        out[label] = {}
        for phase, codes in O.PHASES:
            m = inside & np.isin(rec.phase, codes)
            out[label][phase] = float(act[m, c].mean()) if m.any() else float("nan")
    return out
