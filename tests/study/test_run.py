"""exo study run / status on the simulated plant: files and attributes where study.md says,
the operator's answers recorded, an edited study file refused when it touches a row that ran,
and a trial file from another study refused with nothing changed."""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
from study_fixtures import study_text
from typer.testing import CliRunner

from exo_cli.cli.main import app

runner = CliRunner()


def _init(study_dir: Path, out: str = "S", n: int = 2) -> Path:
    r = runner.invoke(
        app,
        ["study", "init", str(study_dir / "study.toml"), "--out", str(study_dir / out), "--simulate-subjects", str(n)],
    )
    assert r.exit_code == 0, r.output
    return study_dir / out


def _hashes(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_run_writes_files_with_study_attributes_and_operator_answers(study_dir: Path) -> None:
    root = _init(study_dir)
    answers = study_dir / "answers.txt"
    answers.write_text("ready\nskip electrode came off\nready\nwithdraw felt unwell\n")
    r = runner.invoke(app, ["study", "run", str(root), "--answers", str(answers)])
    assert r.exit_code == 0, r.output
    f = root / "sub-P01" / "ses-1" / "sub-P01_ses-1_task-stoop_acq-off_run-1_exo.h5"
    with h5py.File(f, "r") as h:
        assert h.attrs["study"] == "tiny" and h.attrs["condition"] == "off" and int(h.attrs["run"]) == 1
        assert h.attrs["subject"] == "P01" and h.attrs["status"] == "complete"
    dec = (root / "decisions.tsv").read_text()
    assert "skip\telectrode came off" in dec and "withdraw\tfelt unwell" in dec
    s = runner.invoke(app, ["study", "status", str(root)])
    assert s.exit_code == 0, s.output
    assert "half       skipped - electrode came off" in s.output
    assert "withdrawn - felt unwell" in s.output
    scans = (root / "sub-P01" / "ses-1" / "sub-P01_ses-1_scans.tsv").read_text()
    assert "sub-P01_ses-1_task-stoop_acq-off_run-1_exo.h5\tP01:1:0\toff\t1\tcomplete" in scans


def test_edit_touching_a_run_row_refused_adding_a_subject_accepted(study_dir: Path) -> None:
    root = _init(study_dir)
    r = runner.invoke(app, ["study", "run", str(root), "--limit", "2"])
    assert r.exit_code == 0, r.output
    before = _hashes(root)
    text = (root / "study.toml").read_text()
    edited = study_dir / "edited.toml"
    edited.write_text(
        text.replace('"controller.impedance.stiffness_n" = 100.0', '"controller.impedance.stiffness_n" = 120.0')
    )
    r = runner.invoke(app, ["study", "init", str(edited), "--out", str(root)])
    assert r.exit_code == 2
    assert r.output.startswith("error: ") and len(r.output.strip().splitlines()) == 1
    assert "row P01:1:1" in r.output and "changes condition half's settings" in r.output
    assert _hashes(root) == before
    added = study_dir / "added.toml"
    added.write_text(text.replace('subjects = ["P01", "P02"]', 'subjects = ["P01", "P02", "P03"]'))
    r = runner.invoke(app, ["study", "init", str(added), "--out", str(root)])
    assert r.exit_code == 0, r.output
    assert "subjects added: P03" in r.output
    assert "P03" in (root / "plan.tsv").read_text()
    for name, data in before.items():  # every trial file as it was
        if name.endswith(".h5"):
            assert (root / name).read_bytes() == data


def test_trial_file_from_another_study_refused(study_dir: Path) -> None:
    root = _init(study_dir)
    other = _init(study_dir, "T")
    assert runner.invoke(app, ["study", "run", str(other), "--limit", "1"]).exit_code == 0
    src = next((other / "sub-P01" / "ses-1").glob("*.h5"))
    dst = root / "sub-P01" / "ses-1" / src.name
    dst.parent.mkdir(parents=True)
    shutil.copy(src, dst)
    before = _hashes(root)
    for cmd in (["status", str(root)], ["run", str(root)], ["analyze", str(root), "--out", str(study_dir / "R")]):
        r = runner.invoke(app, ["study", *cmd])
        assert r.exit_code == 2, r.output
        lines = r.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(
            f"error: {dst}: this trial file belongs to another study ('tiny', id "
        )
        assert lines[0].endswith("move it out of the study folder.")
    assert _hashes(root) == before
    assert not (study_dir / "R").exists()


def test_study_text_fixture_is_valid() -> None:
    assert 'schema = "exo-study/1"' in study_text()
