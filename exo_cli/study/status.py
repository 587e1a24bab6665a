"""``exo study status``: per subject and condition, what the files say (done, aborted with the
reason, crashed, pending, skipped, withdrawn) and the time the rest of the plan will take."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from exo_cli.study.folder import open_study

SCHEMA = "exo-study-status/1"


def _trial_s(state: Any, row: Any, cache: dict[str, float]) -> float:
    """How long the row's trial takes (its protocol's duration)."""
    key = row.condition
    if key not in cache:
        from exo_cli.study.subjects import Resolver

        try:
            cache[key] = Resolver(state.loaded, "sim").protocol(row.condition, row.subject).body.timing.duration_s
        except Exception:
            cache[key] = float("nan")
    return cache[key]


def status_doc(root: str | Path) -> dict[str, Any]:
    state = open_study(root)
    rows_out = []
    durations: dict[str, float] = {}
    left_s = 0.0
    counts: dict[str, int] = {}
    unknown: set[str] = set()  # conditions whose protocol does not resolve: no duration
    decisions = {(d.row_id, d.action): d.reason for d in state.decisions}
    withdrawn = {d.subject: d.reason for d in state.decisions if d.action == "withdraw"}
    for row in state.plan.rows:
        st = state.row_state(row)
        files = state.files_for(row.row_id)
        reason = ""
        if st == "skipped":
            reason = decisions.get((row.row_id, "skip"), "")
        elif st == "withdrawn":
            reason = withdrawn.get(row.subject, "")
        attempts = [{"file": t.path.name, "run": t.run, "status": t.status, "reason": t.reason} for t in files]
        shown = st
        if st == "pending" and files:
            last = files[-1]
            shown = f"pending after {last.status}"
            reason = last.reason if last.status == "aborted" else "the writer died; the file is kept as it is"
        if st == "pending":
            left_s += row.rest_s + _trial_s(state, row, durations)
            if math.isnan(durations.get(row.condition, 0.0)):
                unknown.add(row.condition)
        counts[st] = counts.get(st, 0) + 1
        rows_out.append(
            {
                "row_id": row.row_id,
                "subject": row.subject,
                "session": row.session,
                "index": row.index,
                "condition": row.condition,
                "repetition": row.repetition,
                "state": st,
                "shown": shown,
                "reason": reason,
                "attempts": attempts,
            }
        )
    return {
        "schema": SCHEMA,
        "study": state.loaded.study.name,
        "folder": str(state.root),
        "counts": counts,
        "planned": len(state.plan.rows),
        "time_left_s": None if unknown else left_s,
        "rows": rows_out,
        "notes": state.plan.notes
        + [
            f"condition {c}: its protocol does not resolve (exo study plan says why): its trials' duration is unknown"
            for c in sorted(unknown)
        ],
    }


def status_text(doc: dict[str, Any]) -> str:
    lines = [f"study {doc['study']} ({doc['folder']}): {doc['planned']} planned trials"]
    by: dict[str, list[dict[str, Any]]] = {}
    for r in doc["rows"]:
        by.setdefault(r["subject"], []).append(r)
    for subject, rows in by.items():
        lines.append(f"{subject}:")
        for r in rows:
            extra = f" - {r['reason']}" if r["reason"] else ""
            tries = [a for a in r["attempts"] if a["status"] != "complete"]
            kept = (
                f" [{len(tries)} earlier file(s) kept: "
                + ", ".join(f"run {a['run']} {a['status']}" for a in tries)
                + "]"
                if tries
                else ""
            )
            lines.append(f"  ses-{r['session']} #{r['index'] + 1} {r['condition']:<10} {r['shown']}{extra}{kept}")
    c = doc["counts"]
    summary = ", ".join(f"{c[k]} {k}" for k in ("done", "pending", "skipped", "withdrawn") if k in c)
    left = doc["time_left_s"]
    lines.append(
        f"{summary}; "
        + (f"time left about {left / 60:.1f} min (trials and rests)" if left is not None else "time left unknown")
    )
    lines += [f"note: {n}" for n in doc["notes"]]
    return "\n".join(lines)
