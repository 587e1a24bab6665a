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


def _kill_and_resume(root: Path, kills: int, rng: np.random.Generator) -> int:
    done_kills = 0
    closed: dict[Path, str] = {}
    seen: set[Path] = set()
    for _ in range(kills + 40):
        proc = subprocess.Popen(
            [sys.executable, "-m", "exo_cli", "study", "run", str(root)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        time.sleep(float(rng.uniform(1.0, 3.5)) if done_kills < kills else 0.0)
        if done_kills < kills and proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
            done_kills += 1
        else:
            _, err = proc.communicate(timeout=300)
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
    root = _init(study_dir, 2)
    kills = _kill_and_resume(root, 3, np.random.default_rng(1))
    assert kills == 3
    _check_end(root)


@pytest.mark.skipif(not HEAVY, reason="heavy: set EXO_HEAVY=1 (20+ kills, about 2 minutes)")
def test_resume_after_twenty_sigkills(study_dir: Path) -> None:
    root = _init(study_dir, 6)
    kills = _kill_and_resume(root, 22, np.random.default_rng(2))
    assert kills >= 20
    _check_end(root)
    crashed = [t for t in open_study(root).trials if t.status == "crashed"]
    assert crashed, "no kill landed inside a trial: the test did not test resuming a crashed trial"
