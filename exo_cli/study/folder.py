"""The study folder (design/study.md "The folder"): its layout, and its state rebuilt from the
files every time it is opened.

The trial files are the truth. Opening a study reads the root attributes of every trial file
under ``sub-*/ses-*/`` (never changing one), refuses a file that belongs to another study or
does not say which row of this plan it is, and rewrites each ``scans.tsv`` from what it found
(atomically, only when it changed). A file a crash left ``running`` is listed as ``crashed``
and never touched. The operator's decisions (skip, withdraw, with their reasons) are in
``decisions.tsv``, appended one whole line at a time.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import hashlib
import io
import json
import os
import re
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from exo_cli import __version__
from exo_cli.errors import ConfigError, ExoError
from exo_cli.study.plan import Plan, PlanRow, make_plan, plan_tsv, task_label
from exo_cli.study.studyfile import LoadedStudy, load_study


class StudyFolderError(ExoError):
    """A study folder whose own files (its description, its decisions) cannot be used as they
    are: too large, not text, not what ``exo study init`` wrote (exit status 2, as for every other
    folder that is not a study)."""

    exit_code = 2


FOLDER_SCHEMA = "exo-study-folder/1"
DESCRIPTION = "dataset_description.json"
STUDY_FILE = "study.toml"
PLAN_FILE = "plan.tsv"
PARTICIPANTS = "participants.tsv"
DECISIONS = "decisions.tsv"
PROTOCOLS = "protocols"
LOCK = ".exo-study.lock"
SCAN_COLUMNS = ("filename", "row_id", "condition", "run", "status", "reason", "sha256")
DECISION_COLUMNS = ("time_utc", "row_id", "subject", "action", "reason")
#: sub-P01_ses-1_task-stoop_acq-k200_run-1_exo.h5 (acq- absent for the MVC trial)
NAME = re.compile(
    r"^sub-(?P<sub>[A-Za-z0-9]+)_ses-(?P<ses>\d+)_task-(?P<task>[A-Za-z0-9]+)"
    r"(?:_acq-(?P<acq>[A-Za-z0-9]+))?_run-(?P<run>\d+)_exo\.h5$"
)
CRASHED = "crashed"


def trial_name(row: PlanRow, run: int) -> str:
    acq = f"_acq-{row.condition}" if row.kind == "task" else ""
    return f"sub-{row.subject}_ses-{row.session}_task-{row.task}{acq}_run-{run}_exo.h5"


def session_dir(root: Path, subject: str, session: int) -> Path:
    return root / f"sub-{subject}" / f"ses-{session}"


#: (inode, size, mtime) -> sha256: a study opened again in one process (the runner opens it
#: before every trial) hashes only the files that changed
_SHA_CACHE: dict[tuple[str, int, int, int], str] = {}


def sha256_file(path: Path) -> str:
    st = path.stat()
    key = (str(path), st.st_ino, st.st_size, st.st_mtime_ns)
    if key in _SHA_CACHE:
        return _SHA_CACHE[key]
    _SHA_CACHE[key] = digest = _sha256(path)
    return digest


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def now_utc() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds").replace("+00:00", "Z")


@dataclass
class TrialRecord:
    """One trial file of the study, as its attributes say."""

    path: Path
    row_id: str
    subject: str
    session: int
    condition: str
    run: int
    status: str  #: complete, aborted, crashed (a writer that died), or running (in progress)
    reason: str
    sha256: str


@dataclass
class Decision:
    time_utc: str
    row_id: str
    subject: str
    action: str  #: ready, skip, withdraw
    reason: str


@dataclass
class StudyState:
    """A study folder as its files say."""

    root: Path
    loaded: LoadedStudy
    plan: Plan
    description: dict[str, Any]
    trials: list[TrialRecord] = field(default_factory=list)
    decisions: list[Decision] = field(default_factory=list)

    @property
    def uid(self) -> str:
        return str(self.description["exo"]["study_uid"])

    def files_for(self, row_id: str) -> list[TrialRecord]:
        return sorted((t for t in self.trials if t.row_id == row_id), key=lambda t: t.run)

    def row_state(self, row: PlanRow) -> str:
        """done / pending / skipped / withdrawn for a planned row."""
        if any(t.status == "complete" for t in self.files_for(row.row_id)):
            return "done"
        for d in self.decisions:
            if d.action == "withdraw" and d.subject == row.subject:
                return "withdrawn"
        for d in self.decisions:
            if d.action == "skip" and d.row_id == row.row_id:
                return "skipped"
        return "pending"

    def next_run(self, row: PlanRow) -> int:
        """The next run number of the row's subject, session, task and condition: one more than
        any file of that name the folder holds (a repeat is never written over a trial)."""
        folder = session_dir(self.root, row.subject, row.session)
        prefix = trial_name(row, 0).rsplit("_run-", 1)[0] + "_run-"
        runs = [0]
        if folder.is_dir():
            for p in folder.iterdir():
                name = p.name.lstrip(".")  # a half-built file (.NAME.PID.part) holds its run too
                if name.startswith(prefix):
                    m = re.match(r"(\d+)_exo\.h5", name[len(prefix) :])
                    if m:
                        runs.append(int(m.group(1)))
        return max(runs) + 1

    def pending_rows(self, subject: str | None = None) -> list[PlanRow]:
        return [
            r for r in self.plan.rows if (subject is None or r.subject == subject) and self.row_state(r) == "pending"
        ]


def is_study(root: Path) -> bool:
    return (root / DESCRIPTION).is_file() and (root / STUDY_FILE).is_file()


def _read_description(root: Path) -> dict[str, Any]:
    path = root / DESCRIPTION
    if not root.is_dir():
        raise ExoError(f"{root}: no such study folder.", exit_code=2)
    if not is_study(root):
        raise ExoError(
            f"{root}: not a study folder (no {DESCRIPTION} and {STUDY_FILE}; make one with exo study init).",
            exit_code=2,
        )
    from exo_cli.untrusted import MAX_TOML_BYTES, read_text_file

    text = read_text_file(path, MAX_TOML_BYTES, "study description", StudyFolderError)
    try:
        doc = json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        raise StudyFolderError(f"{path}: not a readable JSON file.") from None
    exo = doc.get("exo") if isinstance(doc, dict) else None
    if not isinstance(exo, dict) or exo.get("schema") != FOLDER_SCHEMA or not exo.get("study_uid"):
        raise ExoError(f"{path}: not an exo study's description (no exo.schema {FOLDER_SCHEMA!r}).", exit_code=2)
    return dict(doc)


def load_folder_study(root: Path) -> LoadedStudy:
    """The study file of the folder, its protocols read from the folder's own copies."""
    loaded = load_study(root / STUDY_FILE)
    from dataclasses import replace

    mvc = root / PROTOCOLS / loaded.mvc_path.name if loaded.mvc_path is not None else None
    return replace(loaded, protocol_path=root / PROTOCOLS / loaded.protocol_path.name, mvc_path=mvc)


def study_plan(loaded: LoadedStudy) -> Plan:
    from exo_cli.config import read_toml

    data, _ = read_toml(loaded.protocol_path, "protocol")
    return make_plan(loaded.study, task_label(str(data.get("name", "task"))))


def open_study(root: str | Path, *, write_scans: bool = True) -> StudyState:
    """Open a study folder: its files read, every trial file checked, scans.tsv rebuilt."""
    root = Path(root)
    desc = _read_description(root)
    loaded = load_folder_study(root)
    plan = study_plan(loaded)
    state = StudyState(root=root, loaded=loaded, plan=plan, description=desc)
    state.trials = scan_trials(root, state)
    state.decisions = read_decisions(root)
    if write_scans:
        write_scans_tables(state)
    return state


def _attr(value: Any) -> Any:
    """A root attribute as text or a number; anything else (an array, a compound) as its repr,
    so that a damaged file compares unequal instead of raising."""
    import numpy as np

    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, str):
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:  # undecodable bytes h5py kept as surrogates: never written back as they are
            return value.encode("utf-8", "replace").decode("utf-8")
        return value
    if isinstance(value, (int, float)):
        return value
    return repr(value)[:200]


def _show(value: Any) -> str:
    """An attribute value in a one-line refusal: repr, cut to 40 characters."""
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _run_number(value: Any) -> int | None:
    """The ``run`` attribute as a run number, or None when it is not one."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int):
        return value
    if isinstance(value, str) and re.fullmatch(r"\d{1,9}", value.strip()):
        return int(value)
    return None


def _runner_alive(root: Path) -> bool:
    """Is an ``exo study run`` holding the folder's lock now?"""
    path = root / LOCK
    if not path.exists():
        return False
    with path.open("a") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return True
        fcntl.flock(fh, fcntl.LOCK_UN)
    return False


def scan_trials(root: Path, state: StudyState) -> list[TrialRecord]:
    """Every trial file under ``sub-*/ses-*/``; one that is not this study's is refused."""
    import h5py

    live = _runner_alive(root)
    out: list[TrialRecord] = []
    rows = {r.row_id: r for r in state.plan.rows}
    for path in sorted(root.glob("sub-*/ses-*/*.h5")):
        if path.name.startswith("."):
            continue
        m = NAME.match(path.name)
        if m is None:
            raise ExoError(
                f"{path}: not a trial file of this study (its name is not sub-..._run-N_exo.h5).", exit_code=2
            )
        if not path.is_file():
            raise ExoError(
                f"{path}: not a file (a folder with a trial file's name); move it out of the study folder.", exit_code=2
            )
        from exo_cli.untrusted import h5_global_heap_problem

        try:
            heap = h5_global_heap_problem(path)  # its text attributes would hang HDF5 in C code
            if heap:
                raise OSError(heap)
            with h5py.File(path, "r", locking=False) as f:
                attrs = {
                    k: _attr(f.attrs[k])
                    for k in ("study", "study_uid", "study_row", "condition", "run", "status")
                    if k in f.attrs
                }
                reason = str(_attr(f.attrs.get("abort_reason", "")))
        except (OSError, KeyError, TypeError, ValueError, RuntimeError):
            # a file of this study's name that HDF5 cannot open or whose root attributes it
            # cannot read: a writer killed before its first flush (the trial writer publishes
            # only flushed files, so this is rare) or a damaged file; kept, never touched, its
            # run number taken, attributed to no row
            sub, ses = m["sub"], int(m["ses"])
            why = "unreadable: not an HDF5 file that opens (its writer died, or it is damaged)"
            out.append(
                TrialRecord(path, "", sub, ses, m["acq"] or "mvc", int(m["run"]), CRASHED, why, sha256_file(path))
            )
            continue
        if attrs.get("study_uid") != state.uid:
            uid = _show(str(attrs.get("study_uid", ""))[:8])[1:-1] or "none"
            which = f"another study ({_show(attrs['study'])}, id {uid})" if "study" in attrs else "no study"
            raise ExoError(
                f"{path}: this trial file belongs to {which}, not to this one "
                f"({state.loaded.study.name!r}, id {state.uid[:8]}); move it out of the study folder.",
                exit_code=2,
            )
        row = rows.get(str(attrs.get("study_row")))
        sub, ses, acq, run = m["sub"], int(m["ses"]), m["acq"] or "mvc", int(m["run"])
        if (
            row is None
            or (row.subject, row.session, row.condition) != (sub, ses, acq)
            or attrs.get("condition") != acq
            or _run_number(attrs.get("run")) != run
            or path.parent != session_dir(root, sub, ses)
        ):
            raise ExoError(
                f"{path}: its attributes (row {_show(attrs.get('study_row'))}, condition "
                f"{_show(attrs.get('condition'))}, run {_show(attrs.get('run'))}) do not match its name and place "
                "in this study's plan; move it out of the folder.",
                exit_code=2,
            )
        status = str(attrs.get("status"))
        if status == "running":
            status = "running" if live else CRASHED
        out.append(TrialRecord(path, row.row_id, sub, ses, acq, run, status, reason, sha256_file(path)))
    return out


def read_decisions(root: Path) -> list[Decision]:
    path = root / DECISIONS
    if not path.exists():
        return []
    from exo_cli.untrusted import MAX_TSV_BYTES, read_text_file

    text = read_text_file(
        path,
        MAX_TSV_BYTES,
        "decisions table",
        StudyFolderError,
        unreadable="; the operator's decisions cannot be read",
    )
    lines = text.split("\n")
    if not text.endswith("\n"):
        lines = lines[:-1]  # a line a crash cut short is not a decision
    out = []
    for line in lines[1:]:
        cells = line.split("\t")
        if len(cells) == len(DECISION_COLUMNS):
            out.append(Decision(*cells))
    return out


def append_decision(root: Path, d: Decision) -> None:
    path = root / DECISIONS
    new = not path.exists()
    clean = [
        str(x).replace("\t", " ").replace("\n", " ") for x in (d.time_utc, d.row_id, d.subject, d.action, d.reason)
    ]
    with path.open("a", encoding="utf-8") as fh:
        if new:
            fh.write("\t".join(DECISION_COLUMNS) + "\n")
        fh.write("\t".join(clean) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename (a reader or a crash sees
    the old file or the new one), and only if it changes."""
    try:
        if path.read_text(encoding="utf-8") == text:
            return
    except (OSError, UnicodeDecodeError):
        pass
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_scans_tables(state: StudyState) -> None:
    by: dict[tuple[str, int], list[TrialRecord]] = {}
    for t in state.trials:
        by.setdefault((t.subject, t.session), []).append(t)
    for (sub, ses), items in by.items():
        buf = io.StringIO()
        w = csv.writer(buf, delimiter="\t", lineterminator="\n")
        w.writerow(SCAN_COLUMNS)
        for t in sorted(items, key=lambda t: t.path.name):
            w.writerow([f"{t.path.name}", t.row_id, t.condition, t.run, t.status, t.reason, t.sha256])
        write_atomic(session_dir(state.root, sub, ses) / f"sub-{sub}_ses-{ses}_scans.tsv", buf.getvalue())


@contextlib.contextmanager
def runner_lock(root: Path) -> Iterator[None]:
    """One ``exo study run`` at a time on a folder (released by the kernel if it is killed)."""
    with (root / LOCK).open("a") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise ExoError(f"{root}: another exo study run is running on this study.", exit_code=1) from None
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def participants_tsv(loaded: LoadedStudy, codes: list[str]) -> str:
    """participant_id and the protocol's body data for subjects it describes: codes only."""
    from exo_cli.config import read_toml

    data, _ = read_toml(loaded.protocol_path, "protocol")
    bodies = {s.get("id"): s for s in data.get("subjects", []) if isinstance(s, dict)}
    buf = io.StringIO()
    w = csv.writer(buf, delimiter="\t", lineterminator="\n")
    w.writerow(("participant_id", "body_mass_kg", "height_m", "source"))
    for c in codes:
        b = bodies.get(c)
        if b is not None:
            w.writerow((f"sub-{c}", b.get("body_mass_kg", "n/a"), b.get("height_m", "n/a"), "protocol"))
        else:
            from exo_cli.study.subjects import simulated_subject

            sim = simulated_subject(loaded.study.order.seed, c)
            w.writerow(
                (
                    f"sub-{c}",
                    f"{sim['body_mass_kg']:.1f}",
                    f"{sim['height_m']:.3f}",
                    "simulated subject (simulated plant)",
                )
            )
    return buf.getvalue()


PARTICIPANTS_JSON = {
    "participant_id": {"Description": "the subject's code (never a name; the key to people is kept outside)"},
    "body_mass_kg": {"Description": "body mass from the protocol", "Units": "kg"},
    "height_m": {"Description": "height from the protocol", "Units": "m"},
    "source": {"Description": "where the body data come from"},
}


def description_doc(loaded: LoadedStudy, uid: str, protocol_sha: dict[str, str]) -> dict[str, Any]:
    return {
        "Name": loaded.study.name,
        "BIDSVersion": "1.9.0",
        "DatasetType": "raw",
        "GeneratedBy": [{"Name": "exo-cli", "Version": __version__}],
        "exo": {
            "schema": FOLDER_SCHEMA,
            "study_uid": uid,
            "study_sha256": loaded.sha256,
            "protocols": protocol_sha,
            "software_version": __version__,
        },
    }


def write_folder(root: Path, loaded: LoadedStudy, plan: Plan, *, uid: str | None = None) -> None:
    """Write (or, for an accepted edit, rewrite) the study's own files: the description, the
    study file copy, the protocol copies, plan.tsv, participants.tsv. Trial files are never
    touched."""
    root.mkdir(parents=True, exist_ok=True)
    (root / PROTOCOLS).mkdir(exist_ok=True)
    shas: dict[str, str] = {}
    for src in (loaded.protocol_path, loaded.mvc_path):
        if src is None:
            continue
        text = src.read_text(encoding="utf-8")
        dst = root / PROTOCOLS / src.name
        if src.resolve() != dst.resolve():
            write_atomic(dst, text)
        shas[f"{PROTOCOLS}/{src.name}"] = hashlib.sha256(text.encode()).hexdigest()
    doc = description_doc(loaded, uid or uuid.uuid4().hex, shas)
    write_atomic(root / DESCRIPTION, json.dumps(doc, indent=2) + "\n")
    write_atomic(root / STUDY_FILE, loaded.text)
    write_atomic(root / PLAN_FILE, plan_tsv(plan))
    write_atomic(root / PARTICIPANTS, participants_tsv(loaded, list(loaded.study.subjects)))
    write_atomic(root / "participants.json", json.dumps(PARTICIPANTS_JSON, indent=2) + "\n")


def check_not_folder_study(root: Path) -> None:
    if root.exists() and not root.is_dir():
        raise ConfigError(f"{root}: exists and is not a folder.")
