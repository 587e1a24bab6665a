"""``exo study init``: validate a study file and every condition's protocol, then write the
study folder; on an existing study folder, accept the edit only if no row that has a trial
changes (design/study.md "The plan")."""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, replace
from pathlib import Path

from exo_cli.errors import ConfigError
from exo_cli.study.folder import open_study, study_plan, write_folder
from exo_cli.study.plan import Plan
from exo_cli.study.studyfile import LoadedStudy, load_study, parse_study
from exo_cli.study.subjects import Resolver


@dataclass
class InitResult:
    loaded: LoadedStudy
    plan: Plan
    updated: bool  #: an existing study folder whose edit was accepted
    added: list[str]  #: subjects an edit added


def simulated_codes(n: int) -> list[str]:
    width = max(2, len(str(n)))
    return [f"P{i:0{width}d}" for i in range(1, n + 1)]


def _with_subject_line(loaded: LoadedStudy, codes: list[str]) -> LoadedStudy:
    """The study file's text with the planned codes written in (the folder's copy is the study
    as planned)."""
    line = "subjects = [" + ", ".join(f'"{c}"' for c in codes) + "]  # planned by exo study init --simulate-subjects"
    text = loaded.text
    if re.search(r"(?m)^subjects\s*=", text):
        raise ConfigError(f"{loaded.path}: subjects is given; --simulate-subjects plans codes only for a file without.")
    m = re.search(r"(?m)^schema\s*=.*$", text)
    text = text[: m.end()] + "\n" + line + text[m.end() :] if m else line + "\n" + text
    import tomllib

    return parse_study(tomllib.loads(text), text, loaded.path)


def validate_protocols(loaded: LoadedStudy, plant: str = "sim") -> None:
    """Every condition's protocol resolved for every subject (and the MVC protocol): one
    sentence for the first that fails, before anything is written."""
    res = Resolver(loaded, plant)
    for code in loaded.study.subjects or ("P00",):
        for c in loaded.study.condition_ids:
            res.protocol(c, code)
        if loaded.mvc_path is not None:
            res.protocol("mvc", code)


def _protocol_sha(path: Path | None) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path is not None and path.is_file() else None


def check_edit(old_root: Path, new: LoadedStudy, new_plan: Plan) -> list[str]:
    """Refuse an edit that changes a row with a trial (naming it); return the subjects added."""
    state = open_study(old_root, write_scans=False)
    old = state.loaded
    tried = {t.row_id: t for t in state.trials}
    new_rows = {r.row_id: r for r in new_plan.rows}
    same_base = _protocol_sha(old.protocol_path) == _protocol_sha(new.protocol_path)
    same_mvc = _protocol_sha(old.mvc_path) == _protocol_sha(new.mvc_path)
    for row in state.plan.rows:
        if row.row_id not in tried:
            continue
        t = tried[row.row_id]
        nr = new_rows.get(row.row_id)
        what = f"row {row.row_id} ({row.subject} session {row.session}, trial {row.index + 1}: {row.condition})"
        why = None
        if nr is None:
            why = "removes it"
        elif (nr.kind, nr.task, nr.condition, nr.repetition) != (row.kind, row.task, row.condition, row.repetition):
            why = f"makes it {nr.condition} (repetition {nr.repetition})"
        elif row.kind == "mvc" and not same_mvc:
            why = "changes the MVC protocol it ran"
        elif row.kind == "task" and not same_base:
            why = "changes the base protocol it ran"
        elif row.kind == "task":
            was = old.study.condition(row.condition).set if row.condition in old.study.condition_ids else None
            now = new.study.condition(row.condition).set if row.condition in new.study.condition_ids else None
            if was is None or now is None or dict(was) != dict(now):
                why = f"changes condition {row.condition}'s settings"
        if why:
            raise ConfigError(
                f"{new.path}: the edit {why}, but {what} already has a trial ({t.path.name}); "
                "keep that row as planned, or plan the change as a new study folder."
            )
    return [s for s in new.study.subjects if s not in old.study.subjects]


def preview(study_path: Path, *, simulate_subjects: int | None = None) -> tuple[LoadedStudy, Plan]:
    """The validated study and its plan, nothing written (``exo study plan STUDY.toml``)."""
    loaded = load_study(study_path)
    if simulate_subjects is not None:
        loaded = _with_subject_line(loaded, simulated_codes(simulate_subjects))
    if not loaded.study.subjects:
        raise ConfigError(f"{study_path}: subjects is empty: list the codes, or use --simulate-subjects N.")
    validate_protocols(loaded)
    return loaded, study_plan(loaded)


def init_study(study_path: Path, out: Path, *, simulate_subjects: int | None = None) -> InitResult:
    """Validate ``study_path`` and write (or update) the study folder ``out``."""
    loaded = load_study(study_path)
    if simulate_subjects is not None:
        loaded = _with_subject_line(loaded, simulated_codes(simulate_subjects))
    if not loaded.study.subjects:
        raise ConfigError(f"{study_path}: subjects is empty: list the codes, or use --simulate-subjects N.")
    for p in (loaded.protocol_path, loaded.mvc_path):
        if p is not None and not p.is_file():
            raise ConfigError(f"{study_path}: the protocol {p} does not exist.")
    validate_protocols(loaded)
    plan = study_plan(loaded)
    from exo_cli.study.folder import is_study

    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a folder.")
    if out.is_dir() and is_study(out):
        added = check_edit(out, loaded, plan)
        old = open_study(out, write_scans=False)
        _keep_history(out)
        write_folder(out, loaded, plan, uid=old.uid)
        return InitResult(loaded=loaded, plan=plan, updated=True, added=added)
    if out.is_dir() and any(out.iterdir()):
        raise ConfigError(f"{out}: the folder is not empty and is not a study; give a new folder to --out.")
    write_folder(out, loaded, plan)
    return InitResult(loaded=replace(loaded), plan=plan, updated=False, added=[])


def _keep_history(root: Path) -> None:
    """The study file as it was before an accepted edit, kept under history/ (never lost)."""
    from exo_cli.study.folder import STUDY_FILE, now_utc

    hist = root / "history"
    hist.mkdir(exist_ok=True)
    src = root / STUDY_FILE
    stamp = now_utc().replace(":", "")
    dst = hist / f"study-{stamp}.toml"
    k = 1
    while dst.exists():
        dst = hist / f"study-{stamp}-{k}.toml"
        k += 1
    dst.write_bytes(src.read_bytes())
