"""``exo study export --format bids``: a study folder as a BIDS dataset (the ``bids`` extra).

- EMG (the BIDS EMG extension, BEP 042, as mne-bids 0.20 writes it): every complete trial's
  ``/streams/emg`` through ``mne_bids.write_raw_bids(format="BDF", emg_placement=...)`` (BDF by
  edfio), the phase cues as events; mne-bids writes ``channels.tsv`` without the extension's
  ``target_muscle`` and ``placement_scheme`` columns, so they are added from the montage
  (muscle, side, level, placement text).
- Trunk motion (Motion-BIDS): the IMU's trunk angle and rate per tick as
  ``..._tracksys-imu_motion.tsv`` with its ``channels.tsv`` and ``motion.json``, written here:
  mne-bids has a ``motion`` datatype and a ``tracking_system`` entity but no writer for it.
  File names follow the BIDS template (``task-X_tracksys-Y_acq-Z_run-N``); mne-bids' BIDSPath
  puts ``tracksys`` after ``run``.
- participants.tsv: codes only, from the study.

Nothing is written over: the output folder must be new or empty.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from exo_cli.errors import ExoError
from exo_cli.study.folder import StudyState, TrialRecord, open_study


def _require() -> None:
    import importlib.util

    missing = [m for m in ("mne", "mne_bids", "edfio") if importlib.util.find_spec(m) is None]
    if missing:
        raise ExoError(
            f"exo study export --format bids needs {', '.join(missing)}: pip install 'exo-cli[bids]'.", exit_code=2
        )


def _events(signals: dict[str, np.ndarray], t0: float) -> tuple[list[float], list[str]]:
    """The onsets of every flexion and extension phase (from the ticks' phase), in s from ``t0``."""
    phase = np.asarray(signals["phase"])
    time = np.asarray(signals["time"], dtype=float)
    change = np.flatnonzero(np.diff(phase) != 0) + 1
    onsets, names = [], []
    for i in change:
        if phase[i] in (0, 1):
            onsets.append(float(time[i] - t0))
            names.append("flexion" if phase[i] == 0 else "extension")
    return onsets, names


def _emg(rec: TrialRecord, root: Path, state: StudyState) -> dict[str, Any] | None:
    import warnings

    import mne
    from mne_bids import BIDSPath, write_raw_bids

    from exo_cli.trial.reader import load_trial
    from exo_cli.trial.streams import read_stream, stream_names

    names = [n for n in stream_names(rec.path) if n.lower().startswith("emg")]
    if not names:
        return None
    s = read_stream(rec.path, names[0])
    meta = s.meta
    fs = float(meta.nominal_rate_hz)
    info = mne.create_info(list(meta.channel_labels), fs, ch_types="emg")
    raw = mne.io.RawArray(np.asarray(s.data, dtype=float).T, info, verbose=False)
    trial = load_trial(rec.path, channels=("time", "phase", "cycle"), truth=False)
    onsets, desc = _events(trial.signals, float(s.time[0]) if len(s.time) else 0.0)
    if onsets:
        raw.set_annotations(mne.Annotations(onsets, [0.0] * len(onsets), desc))
    task = str(trial.attrs.get("task", "stoop"))
    acq = None if rec.condition == "mvc" else rec.condition
    bp = BIDSPath(
        subject=rec.subject,
        session=str(rec.session),
        task=task if rec.condition != "mvc" else "mvc",
        acquisition=acq,
        run=rec.run,
        datatype="emg",
        root=root,
    )
    with warnings.catch_warnings(), mne.utils.use_log_level("error"):
        warnings.simplefilter("ignore")  # "no electrode locations", "BDF padded": said in the notes instead
        write_raw_bids(
            raw, bp, format="BDF", emg_placement="ChannelSpecific", allow_preload=True, overwrite=False, verbose=False
        )
    _add_emg_columns(bp.copy().update(suffix="channels", extension=".tsv").fpath, meta, state)
    return {"trial": rec.path.name, "emg": str(bp.fpath.relative_to(root))}


def _add_emg_columns(path: Path, meta: Any, state: StudyState) -> None:
    """The BIDS EMG extension's ``target_muscle``, ``placement_scheme`` and
    ``placement_description`` columns, from the montage."""
    placements: dict[str, str] = {}
    try:
        from exo_cli.study.subjects import Resolver

        code = state.loaded.study.subjects[0]
        body = Resolver(state.loaded, "sim").protocol(state.loaded.study.condition_ids[0], code).body
        for ch in getattr(getattr(body, "emg", None), "channels", ()) or ():
            placements[str(ch.label)] = str(getattr(ch, "placement", "") or "")
    except Exception:
        placements = {}
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh, delimiter="\t"))
    labels = list(meta.channel_labels)
    muscles = list(meta.muscles or ("",) * len(labels))
    sides = list(meta.sides or ("",) * len(labels))
    levels = list(meta.levels or ("",) * len(labels))
    for r in rows:
        if r["name"] in labels:
            i = labels.index(r["name"])
            r["target_muscle"] = " ".join(x for x in (sides[i], muscles[i]) if x) or "n/a"
            r["placement_scheme"] = "ChannelSpecific"
            where = placements.get(r["name"]) or (f"at {levels[i]}" if levels[i] else "")
            r["placement_description"] = where or "n/a"
    cols = list(rows[0].keys()) if rows else []
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, delimiter="\t", lineterminator="\n")
        w.writeheader()
        w.writerows(rows)


def _motion(rec: TrialRecord, root: Path) -> str:
    from exo_cli.trial.reader import load_trial

    trial = load_trial(rec.path, channels=("time", "trunk_angle", "trunk_velocity"), truth=False)
    sig = trial.signals
    task = "mvc" if rec.condition == "mvc" else str(trial.attrs.get("task", "stoop"))
    acq = "" if rec.condition == "mvc" else f"_acq-{rec.condition}"
    stem = f"sub-{rec.subject}_ses-{rec.session}_task-{task}_tracksys-imu{acq}_run-{rec.run}"
    folder = root / f"sub-{rec.subject}" / f"ses-{rec.session}" / "motion"
    folder.mkdir(parents=True, exist_ok=True)
    data = np.column_stack([sig["trunk_angle"], sig["trunk_velocity"]])
    np.savetxt(folder / f"{stem}_motion.tsv", data, delimiter="\t", fmt="%.6g")
    rate = float(trial.attrs.get("rate_hz", 1000.0))
    with (folder / f"{stem}_channels.tsv").open("w") as fh:
        fh.write("name\tcomponent\ttype\ttracked_point\tunits\n")
        fh.write("trunk_angle\tx\tORNT\ttrunk\trad\n")
        fh.write("trunk_velocity\tx\tGYRO\ttrunk\trad/s\n")
    desc = {
        "TaskName": task,
        "SamplingFrequency": rate,
        "TrackingSystemName": "trunk IMU (sensor fusion, pitch = trunk flexion; exo-trial/1 /signals)",
        "MotionChannelCount": 2,
        "ORNTChannelCount": 1,
        "GYROChannelCount": 1,
        "TrackedPointsCount": 1,
        "RecordingDuration": float(sig["time"][-1] - sig["time"][0]) if len(sig["time"]) else 0.0,
        "SubjectArtefactDescription": "n/a",
    }
    (folder / f"{stem}_motion.json").write_text(json.dumps(desc, indent=2) + "\n")
    return str((folder / f"{stem}_motion.tsv").relative_to(root))


def export_bids(study_dir: Path, out: Path) -> dict[str, Any]:
    _require()
    from mne_bids import make_dataset_description

    state = open_study(study_dir)
    if out.exists() and any(out.iterdir()):
        raise ExoError(f"{out}: the folder exists and is not empty; give a new folder to --out.", exit_code=1)
    done = [t for t in state.trials if t.status == "complete"]
    if not done:
        raise ExoError(f"{study_dir}: no complete trial to export.", exit_code=2)
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Any] = {"emg": [], "motion": [], "no_emg": []}
    for rec in done:
        e = _emg(rec, out, state)
        if e is None:
            written["no_emg"].append(rec.path.name)
        else:
            written["emg"].append(e["emg"])
        written["motion"].append(_motion(rec, out))
    make_dataset_description(
        path=out,
        name=state.loaded.study.name,
        dataset_type="raw",
        overwrite=True,
        generated_by=[{"Name": "exo-cli"}],
        verbose=False,
    )
    # participants: codes only (mne-bids' own file carries columns the study does not have)
    (out / "participants.tsv").write_text(
        "participant_id\n" + "".join(f"sub-{c}\n" for c in state.loaded.study.subjects)
    )
    pj = out / "participants.json"
    pj.write_text(json.dumps({"participant_id": {"Description": "the subject's code, never a name"}}, indent=2) + "\n")
    written["notes"] = [
        "EMG written by mne-bids (BDF via edfio) with the EMG extension's target_muscle and placement_scheme added "
        "to channels.tsv; no electrode coordinates (no coordsystem.json): the montage gives placements as text; "
        "BDF holds whole data records, so mne pads the last with edge values (under 1 s past the recording's end)",
        "motion written by exo-cli to the Motion-BIDS layout (mne-bids has no motion writer); not validated with "
        "the BIDS validator (not installed here)",
    ]
    return written
