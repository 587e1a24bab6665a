"""The plan (design/study.md "The plan"): one row per planned trial, deterministic from the study
file and its seed, the MVC trial first in each session.

A row is named by ``row_id`` = ``SUBJECT:SESSION:INDEX`` (``P01:1:0`` is P01's first trial of
session 1): the id a trial file carries (``study_row``) and what an edited study file must not
change once the row has a trial.
"""

from __future__ import annotations

import csv
import io
import re
from dataclasses import asdict, dataclass

from exo_cli.study.designs import random_order, sequences
from exo_cli.study.studyfile import StudyFile

MVC = "mvc"
KIND_MVC, KIND_TASK = "mvc", "task"
COLUMNS = ("row_id", "subject", "session", "index", "kind", "task", "condition", "repetition", "sequence", "rest_s")


@dataclass(frozen=True)
class PlanRow:
    row_id: str
    subject: str
    session: int
    index: int
    kind: str  #: "mvc" or "task"
    task: str  #: the files' task- label
    condition: str  #: a condition id, or "mvc"
    repetition: int  #: from 1: the condition's block within the session
    sequence: int  #: which of the design's sequences (-1: drawn, random design)
    rest_s: float  #: the rest before this trial (0 for a session's first)

    def key(self) -> tuple[str, int, int]:
        return (self.subject, self.session, self.index)


def task_label(protocol_name: str) -> str:
    """The BIDS task label of a protocol: the first run of letters and digits of its name
    (``stoop-8s`` -> ``stoop``)."""
    m = re.match(r"[A-Za-z0-9]+", protocol_name)
    return m.group(0) if m else "task"


@dataclass(frozen=True)
class Plan:
    rows: list[PlanRow]
    notes: list[str]
    n_sequences: int

    def for_subject(self, code: str) -> list[PlanRow]:
        return [r for r in self.rows if r.subject == code]

    def row(self, row_id: str) -> PlanRow | None:
        for r in self.rows:
            if r.row_id == row_id:
                return r
        return None


def make_plan(study: StudyFile, task: str) -> Plan:
    """The plan of ``study``; ``task``: the base protocol's task label."""
    ids = study.condition_ids
    n = len(ids)
    o = study.order
    seqs = sequences(o.design, n) if o.design != "random" else []
    m = len(seqs)
    notes: list[str] = []
    n_subj = len(study.subjects)
    if o.design in ("williams", "latin") and n > 1:
        what = "position and predecessor" if o.design == "williams" else "position"
        if n_subj < m:
            notes.append(
                f"{n_subj} subject(s) for {m} {o.design} sequences: the order is not counterbalanced "
                f"({what}) until {m} subjects have run"
            )
        elif n_subj % m:
            notes.append(
                f"{n_subj} subjects is not a multiple of the {m} {o.design} sequences: the last "
                f"{n_subj % m} subject(s) leave the {what} balance incomplete"
            )
    rows: list[PlanRow] = []
    for k, code in enumerate(study.subjects):
        for s in range(1, study.sessions + 1):
            index = 0
            if study.mvc is not None:
                rows.append(PlanRow(f"{code}:{s}:{index}", code, s, index, KIND_MVC, MVC, MVC, 1, -1, 0.0))
                index += 1
            if m:
                q = (k + s - 1) % m
                order = seqs[q]
            else:
                q = -1
                order = random_order(n, o.seed, code, s)
            for b in range(o.repeat_blocks):
                for c in order:
                    rest = o.rest_s if index > 0 else 0.0
                    rows.append(PlanRow(f"{code}:{s}:{index}", code, s, index, KIND_TASK, task, ids[c], b + 1, q, rest))
                    index += 1
    return Plan(rows=rows, notes=notes, n_sequences=m)


def plan_tsv(plan: Plan) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, delimiter="\t", lineterminator="\n")
    w.writerow(COLUMNS)
    for r in plan.rows:
        d = asdict(r)
        w.writerow([d[c] if c != "rest_s" else f"{r.rest_s:g}" for c in COLUMNS])
    return buf.getvalue()


def plan_text(plan: Plan, design: str) -> str:
    """The plan as the terminal shows it: per subject and session, the conditions in order."""
    lines = []
    by: dict[tuple[str, int], list[PlanRow]] = {}
    for r in plan.rows:
        by.setdefault((r.subject, r.session), []).append(r)
    for (code, s), rows in by.items():
        seq = rows[-1].sequence
        tag = f"sequence {seq + 1}" if seq >= 0 else "drawn"
        lines.append(f"{code} ses-{s} ({design} {tag}): " + " -> ".join(r.condition for r in rows))
    lines += [f"note: {n}" for n in plan.notes]
    return "\n".join(lines)
