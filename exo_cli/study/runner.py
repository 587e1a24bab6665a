"""``exo study run``: the next planned trials in order, each written where study.md says.

Every row is looked up in the files first (:func:`exo_cli.study.folder.open_study`), so a run
killed at any moment resumes where it stopped: a row is done only when a ``complete`` file of
it exists; an ``aborted`` or ``crashed`` file stays and the row's repeat is the next run number;
nothing is ever overwritten (the trial writer refuses an existing name). Trials run in this
process through :func:`exo_cli.run.session.run_session`, one subject's one trial at a time.

On the rig (or with ``operator=True``) the runner stops before each trial for the operator:
what comes next and the rest left; ``ready``, ``skip REASON`` or ``withdraw REASON``, each
appended to ``decisions.tsv``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from exo_cli.errors import ConfigError, ExoError
from exo_cli.study.folder import (
    Decision,
    StudyState,
    append_decision,
    now_utc,
    open_study,
    runner_lock,
    session_dir,
    trial_name,
)
from exo_cli.study.plan import PlanRow
from exo_cli.study.subjects import Resolver, trial_seed

#: a row whose trial stops this many times in one ``exo study run`` is left for the operator
MAX_ATTEMPTS = 3

Ask = Callable[[str], str]
Say = Callable[[str], None]


@dataclass
class RunReport:
    ran: list[tuple[str, str, str]] = field(default_factory=list)  #: (row, file, status)
    skipped: list[str] = field(default_factory=list)
    withdrawn: list[str] = field(default_factory=list)
    stopped: str | None = None  #: why the run ended before the plan did
    exit_code: int = 0


def line_asker(lines: Iterator[str], echo: Say) -> Ask:
    """Answers read line by line (``--answers FILE``, or standard input without a terminal),
    each echoed after its prompt; no more lines is EOF (the run stops)."""

    def ask(prompt: str) -> str:
        line = next(lines, None)
        if line is None:
            raise EOFError
        echo(f"{prompt}{line.rstrip()}")
        return line

    return ask


def parse_answer(text: str) -> tuple[str, str]:
    """``ready`` / ``skip REASON`` / ``withdraw REASON`` / ``quit``: (action, reason)."""
    word, _, reason = text.strip().partition(" ")
    word = word.lower()
    if word in ("", "r", "ready", "y", "yes"):
        return "ready", ""
    if word in ("s", "skip", "w", "withdraw"):
        action = "skip" if word.startswith("s") else "withdraw"
        if not reason.strip():
            raise ValueError(f"{action} needs a reason: {action} REASON")
        return action, reason.strip()
    if word in ("q", "quit", "stop"):
        return "quit", ""
    raise ValueError("answer ready, skip REASON, withdraw REASON or quit")


def _rest_left(state: StudyState, row: PlanRow) -> float:
    """The rest before ``row`` still to wait: its planned rest less the time since the
    subject's last trial file of the session was last written."""
    if row.rest_s <= 0:
        return 0.0
    folder = session_dir(state.root, row.subject, row.session)
    last = [t.path.stat().st_mtime for t in state.trials if t.subject == row.subject and t.session == row.session]
    if not last or not folder.is_dir():
        return 0.0
    return max(0.0, row.rest_s - (time.time() - max(last)))


def run_study(
    root: Path,
    *,
    plant: str = "sim",
    rig: Path | None = None,
    subject: str | None = None,
    operator: bool = False,
    ask: Ask | None = None,
    say: Say = print,
    limit: int | None = None,
    wait_rests: bool | None = None,
) -> RunReport:
    """Run the pending rows of ``root`` (one ``subject`` only if given), at most ``limit``."""
    if plant not in ("sim", "rig"):
        raise ConfigError(f"--plant must be sim or rig, not {plant!r}.")
    if plant == "rig" and rig is None:
        raise ConfigError("--plant rig needs --rig RIG.toml (the rig configuration file).")
    if plant == "sim" and rig is not None:
        raise ConfigError("--rig is only used with --plant rig.")
    operator = operator or plant == "rig"
    wait = plant == "rig" if wait_rests is None else wait_rests
    root = Path(root)
    state = open_study(root)
    if subject is not None and subject not in state.loaded.study.subjects:
        raise ConfigError(
            f"{root}: no subject {subject!r} in the study (subjects: {', '.join(state.loaded.study.subjects)})."
        )
    report = RunReport()
    resolver = Resolver(state.loaded, plant)
    attempts: dict[str, int] = {}
    with runner_lock(root):
        while limit is None or len(report.ran) < limit:
            state = open_study(root)  # the files are the truth, every time
            pending = state.pending_rows(subject)
            if not pending:
                break
            row = pending[0]
            if attempts.get(row.row_id, 0) >= MAX_ATTEMPTS:
                report.stopped = (
                    f"row {row.row_id} stopped {MAX_ATTEMPTS} times in this run; look at its files "
                    "(exo study status) before running it again"
                )
                report.exit_code = 3
                break
            if operator:
                action = _ask_operator(state, row, ask, say, wait)
                if action == "quit":
                    report.stopped = "the operator stopped the run"
                    break
                if action in ("skip", "withdraw"):
                    (report.skipped if action == "skip" else report.withdrawn).append(row.row_id)
                    continue
            elif row.rest_s > 0:
                say(f"rest {row.rest_s:g} s before {row.row_id} (not waited on the simulated plant)")
            attempts[row.row_id] = attempts.get(row.row_id, 0) + 1
            status, name, interrupted = _run_row(state, row, resolver, plant, rig, say)
            report.ran.append((row.row_id, name, status))
            if interrupted:
                report.stopped = "stopped by a signal; the trial file is kept, marked aborted"
                report.exit_code = 130
                break
    return report


def _ask_operator(state: StudyState, row: PlanRow, ask: Ask | None, say: Say, wait: bool) -> str:
    if ask is None:
        raise ExoError("the operator's answers are needed (a terminal, or --answers FILE).", exit_code=2)
    left = _rest_left(state, row)
    what = "MVC trial" if row.kind == "mvc" else f"condition {row.condition}"
    label = ""
    if row.kind == "task":
        label = state.loaded.study.condition(row.condition).label
        label = f" ({label})" if label else ""
    say(f"next: {row.subject} session {row.session}, trial {row.index + 1}: {what}{label}; rest left {left:.0f} s")
    while True:
        try:
            answer = ask("ready / skip REASON / withdraw REASON / quit > ")
        except EOFError:
            return "quit"
        try:
            action, reason = parse_answer(answer)
        except ValueError as err:
            say(str(err))
            continue
        break
    if action != "quit":
        append_decision(state.root, Decision(now_utc(), row.row_id, row.subject, action, reason))
    if action == "ready" and wait and left > 0:
        say(f"resting {left:.0f} s")
        time.sleep(left)
    return action


def _run_row(
    state: StudyState, row: PlanRow, resolver: Resolver, plant: str, rig: Path | None, say: Say
) -> tuple[str, str, bool]:
    from exo_cli.run.session import SessionOptions, run_session
    from exo_cli.safety import supervisor as sup

    protocol = resolver.protocol(row.condition, row.subject)
    subj = protocol.subjects[0]
    run = state.next_run(row)
    name = trial_name(row, run)
    seed = trial_seed(state.loaded.study.order.seed, row.subject)
    attrs: dict[str, Any] = {
        "study": state.loaded.study.name,
        "study_uid": state.uid,
        "study_row": row.row_id,
        "condition": row.condition,
        "run": run,
        "session": row.session,
        "task": row.task,
    }
    opts = SessionOptions(
        seed=seed,
        out=session_dir(state.root, row.subject, row.session),
        root_attrs=attrs,
        filenames=[name],
        cli={"command": "exo study run", "row": row.row_id, "run": run, "plant": plant},
    )
    plant_obj = None
    if plant == "rig":
        from exo_cli.rig.session import open_rig_plant
        from exo_cli.run.cues import stderr_cue

        opts.cue = stderr_cue
        assert rig is not None
        plant_obj = open_rig_plant(rig, protocol, subj)
    say(f"{row.row_id}: {name} ...")
    try:
        result = run_session(protocol, [subj], opts, plant=plant_obj)
    finally:
        if plant_obj is not None:
            plant_obj.close()  # drive mode 0 held, then the bus and the IMU port closed
    out = result.outcomes[0]
    stop = result.loop.stops[0]
    interrupted = stop is not None and stop.code == sup.INTERRUPT
    say(f"{row.row_id}: {name} {out.status}" + (f" ({out.reason})" if out.reason else ""))
    return out.status, name, interrupted
