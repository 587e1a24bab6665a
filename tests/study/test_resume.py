"""Resume: ``exo study run`` killed with SIGKILL at random moments and resumed each time ends
with every planned row complete exactly once, every aborted or crashed file kept, and no file
changed after it was closed (sha256). The fast slice kills a few times; EXO_HEAVY=1 kills at
least 20 times across a study (design/study.md, issue 28)."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from exo_cli.study.folder import open_study

HEAVY = bool(os.environ.get("EXO_HEAVY"))


def _init(study_dir: Path, n_subjects: int) -> Path:
    out = study_dir / "S"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "exo_cli",
            "study",
            "init",
            str(study_dir / "study.toml"),
            "--out",
            str(out),
            "--simulate-subjects",
            str(n_subjects),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    return out


def _closed_files(root: Path) -> dict[Path, str]:
    """sha256 of every trial file whose status is no longer ``running``."""
    out = {}
    for p in root.glob("sub-*/ses-*/*.h5"):
        if p.name.startswith("."):
            continue
        try:
            with h5py.File(p, "r", locking=False) as f:
                status = f.attrs["status"]
        except OSError:
            continue
        if status != "running":
            out[p] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


#: the last trial's length, from its "..." line to its "complete" line (s): the kills inside a
#: trial are drawn over it, so that they land within this trial or the next whatever the
#: machine's speed (0.2 s a trial on a quiet machine, several times that under load)
_TRIAL_S = [0.5]


def _start_and_kill(root: Path, rng: np.random.Generator, *, term: bool = False) -> subprocess.Popen[str]:
    """Start ``exo study run`` and SIGKILL it at a random moment: mostly a random time after a
    trial has started (inside the loop, the writer's flushes, the close, the compression, the
    next trial's start), sometimes at any time from the start (imports, the scan of the folder)."""
    proc = subprocess.Popen(
        [sys.executable, "-u", "-m", "exo_cli", "study", "run", str(root)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    started: list[Path] = []
    event = threading.Event()

    def watch() -> None:
        assert proc.stdout is not None
        t_start = 0.0
        for line in proc.stdout:
            text = line.rstrip()
            if text.endswith("..."):  # "P01:1:0: sub-P01_ses-1_..._exo.h5 ..."
                row, name = text.split(": ")[0], text.split(": ")[1].split(" ")[0]
                code, ses, _ = row.split(":")
                started.append(root / f"sub-{code}" / f"ses-{ses}" / name)
                t_start = time.monotonic()
                event.set()
            elif text.endswith(" complete") and t_start and len(started) > 1:
                # not a process's first trial: that one also loads the compiled kernels (about
                # 1 s), and a window that long ran through several rows (the plan ran out: 2 == 3)
                _TRIAL_S[0] = time.monotonic() - t_start

    threading.Thread(target=watch, daemon=True).start()
    sig = signal.SIGKILL
    if term or rng.uniform() < 0.75:
        # once the trial's file exists (its writer built, the loop about to run), a random time
        # within the trial, its close, compression and the next trial's start
        event.wait(timeout=60)
        deadline = time.monotonic() + 30
        while started and not started[-1].exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.005)
        time.sleep(0.2 if term else float(rng.uniform(0.0, 1.25 * _TRIAL_S[0])))
        if term or rng.uniform() < 0.15:
            sig = signal.SIGTERM  # the trial stops safely and closes aborted; the run exits 130
    else:
        # from the start: the imports, the folder's scan, the first trial (0.6-1 s in)
        time.sleep(float(rng.uniform(0.3, 1.0 + 1.25 * _TRIAL_S[0])))
    if proc.poll() is None:
        os.kill(proc.pid, sig)
    proc.wait(timeout=60)
    return proc


def _kill_and_resume(root: Path, kills: int, rng: np.random.Generator) -> int:
    done_kills = 0
    closed: dict[Path, str] = {}
    seen: set[Path] = set()
    for i in range(kills + 60):
        if done_kills < kills:
            proc = _start_and_kill(root, rng, term=i == 1)
            if proc.returncode == -signal.SIGKILL:
                done_kills += 1
            if proc.returncode == 0:
                break  # the plan ran out before the kills did
        else:
            proc = subprocess.Popen(
                [sys.executable, "-m", "exo_cli", "study", "run", str(root)],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            )
            _, err = proc.communicate(timeout=600)
            assert proc.returncode == 0, err
        files = {p for p in root.glob("sub-*/ses-*/*.h5") if not p.name.startswith(".")}
        assert seen <= files, f"files lost: {seen - files}"  # nothing is ever removed
        seen = files
        now = _closed_files(root)
        for p, h in closed.items():
            assert now.get(p) == h, f"{p.name} changed after it was closed"
        closed.update(now)
        if proc.returncode == 0:
            break
    return done_kills


def _check_end(root: Path) -> None:
    state = open_study(root)
    assert not state.pending_rows()
    for row in state.plan.rows:
        complete = [t for t in state.files_for(row.row_id) if t.status == "complete"]
        assert len(complete) == 1, (row.row_id, [t.path.name for t in state.files_for(row.row_id)])
        runs = [t.run for t in state.files_for(row.row_id)]
        assert runs == sorted(set(runs))  # every attempt its own run number
    # every file not complete is kept and listed: aborted or crashed
    others = [t for t in state.trials if t.status != "complete"]
    assert all(t.status in ("aborted", "crashed") for t in others)


def test_resume_after_sigkill_fast_slice(study_dir: Path) -> None:
    # 4 subjects (12 rows): the kills are drawn over about one trial's length (_TRIAL_S), so
    # the plan does not run out before the third
    root = _init(study_dir, 4)
    kills = _kill_and_resume(root, 3, np.random.default_rng(1))
    assert kills == 3
    _check_end(root)


@pytest.mark.skipif(not HEAVY, reason="heavy: set EXO_HEAVY=1 (20+ kills, about 2 minutes)")
def test_resume_after_twenty_sigkills(study_dir: Path) -> None:
    # trials of 4 cycles (about 17 s simulated, a second or two of wall time): most kills land
    # inside one
    study = study_dir / "study.toml"
    study.write_text(study.read_text().replace('"timing.cycles" = 1', '"timing.cycles" = 4'))
    root = _init(study_dir, 4)
    kills = _kill_and_resume(root, 22, np.random.default_rng(2))
    assert kills >= 20
    _check_end(root)
    trials = open_study(root).trials
    crashed = [t for t in trials if t.status == "crashed"]
    aborted = [t for t in trials if t.status == "aborted"]
    print(
        f"{kills} SIGKILLs; {len(trials)} files: {len(crashed)} crashed, {len(aborted)} aborted (SIGTERM), "
        f"{len(trials) - len(crashed) - len(aborted)} complete"
    )
    assert crashed, "no kill landed inside a trial: the test did not test resuming a crashed trial"
    assert aborted, "the SIGTERM did not stop a trial: the test did not keep an aborted file"
