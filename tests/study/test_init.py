"""exo study init and plan: the folder, the plan, and bad input refused in one sentence with
nothing written."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from study_fixtures import study_text
from typer.testing import CliRunner

from exo_cli.cli.main import app

runner = CliRunner()


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_init_writes_the_folder_and_prints_the_plan(study_dir: Path) -> None:
    out = study_dir / "S"
    r = runner.invoke(
        app, ["study", "init", str(study_dir / "study.toml"), "--out", str(out), "--simulate-subjects", "6"]
    )
    assert r.exit_code == 0, r.output
    assert "P01 ses-1 (williams sequence 1): off -> half -> full" in r.output
    desc = json.loads((out / "dataset_description.json").read_text())
    assert desc["exo"]["schema"] == "exo-study-folder/1" and desc["exo"]["study_uid"]
    rows = list(csv.DictReader((out / "plan.tsv").open(), delimiter="\t"))
    assert len(rows) == 18 and {r["subject"] for r in rows} == {f"P0{i}" for i in range(1, 7)}
    parts = list(csv.DictReader((out / "participants.tsv").open(), delimiter="\t"))
    assert [p["participant_id"] for p in parts] == [f"sub-P0{i}" for i in range(1, 7)]
    # the copy is the study as planned: its codes written in
    assert 'subjects = ["P01"' in (out / "study.toml").read_text()
    assert (out / "protocols" / "stoop-8s.toml").is_file()
    p = runner.invoke(app, ["study", "plan", str(out)])
    assert p.exit_code == 0 and "P06 ses-1 (williams sequence 6)" in p.output
    # a study file alone: checked and planned, nothing written
    before = sorted(study_dir.rglob("*"))
    q = runner.invoke(app, ["study", "plan", str(study_dir / "study.toml"), "--simulate-subjects", "2"])
    assert q.exit_code == 0 and "P02 ses-1 (williams sequence 2): half -> full -> off" in q.output
    assert sorted(study_dir.rglob("*")) == before
    assert float(parts[0]["body_mass_kg"]) > 50  # the simulated subject's drawn body


def test_mvc_first_and_repeat_blocks(study_dir: Path) -> None:
    mvc = study_dir / "mvc.toml"
    mvc.write_bytes((study_dir / "stoop-8s.toml").read_bytes())
    text = study_text(subjects='["P01", "P02"]').replace("rest_s = 30.0", "rest_s = 30.0\nrepeat_blocks = 2")
    text += '\n[mvc]\nprotocol = "mvc.toml"\nset = { "timing.cycles" = 1 }\n'
    (study_dir / "study.toml").write_text(text)
    r = runner.invoke(app, ["study", "init", str(study_dir / "study.toml"), "--out", str(study_dir / "S")])
    assert r.exit_code == 0, r.output
    rows = list(csv.DictReader((study_dir / "S" / "plan.tsv").open(), delimiter="\t"))
    p01 = [r["condition"] for r in rows if r["subject"] == "P01"]
    assert p01 == ["mvc", "off", "half", "full", "off", "half", "full"]
    assert [float(r["rest_s"]) for r in rows if r["subject"] == "P01"][:2] == [0.0, 30.0]


def _refused(study_dir: Path, text: str, *words: str) -> None:
    (study_dir / "study.toml").write_text(text)
    before = _tree(study_dir)
    r = runner.invoke(app, ["study", "init", str(study_dir / "study.toml"), "--out", str(study_dir / "S")])
    assert r.exit_code != 0
    err = r.output.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), r.output
    for w in words:
        assert w in err[0], err[0]
    assert "Traceback" not in r.output
    assert _tree(study_dir) == before  # nothing written


def test_unknown_condition_key(study_dir: Path) -> None:
    _refused(study_dir, study_text(subjects='["P01"]') + "stifness = 3\n", "conditions[2].stifness", "not a known key")


def test_unknown_protocol_key_in_set(study_dir: Path) -> None:
    conds = '[[conditions]]\nid = "a"\nset = { "controller.impedance.stiffnes_n" = 1.0 }\n'
    _refused(study_dir, study_text(subjects='["P01"]', conditions=conds), "conditions[0] (a)", "stiffnes_n")


def test_out_of_range_value_in_set(study_dir: Path) -> None:
    conds = '[[conditions]]\nid = "a"\nset = { "controller.impedance.stiffness_n" = -5.0 }\n'
    _refused(study_dir, study_text(subjects='["P01"]', conditions=conds), "conditions[0] (a)", "stiffness_n")


def test_duplicate_condition_ids(study_dir: Path) -> None:
    conds = '[[conditions]]\nid = "a"\n[[conditions]]\nid = "a"\n'
    _refused(study_dir, study_text(subjects='["P01"]', conditions=conds), "conditions[1].id 'a'", "two conditions")


def test_subject_code_that_looks_like_a_name(study_dir: Path) -> None:
    _refused(study_dir, study_text(subjects='["P01", "anna"]'), "subjects[1]", "looks like a name", "P01")
    _refused(study_dir, study_text(subjects='["Anna Smith"]'), "subjects[0]", "contains a space", "code")


def test_not_a_study_folder(tmp_path: Path) -> None:
    (tmp_path / "x.txt").write_text("x")
    out = ["--out", str(tmp_path / "R")]
    for cmd in (["plan"], ["status"], ["run"], ["analyze", *out], ["export", *out]):
        r = runner.invoke(app, ["study", cmd[0], str(tmp_path), *cmd[1:]])
        assert r.exit_code == 2, r.output
        assert r.output.strip().splitlines() == [
            f"error: {tmp_path}: not a study folder (no dataset_description.json and study.toml; "
            "make one with exo study init)."
        ]
    assert [p.name for p in tmp_path.iterdir()] == ["x.txt"]


def test_wrong_schema(study_dir: Path) -> None:
    _refused(
        study_dir, study_text(subjects='["P01"]').replace("exo-study/1", "exo-study/9"), "schema must be 'exo-study/1'"
    )


def test_a_folder_whose_own_files_cannot_be_read_is_refused_with_status_2(study_dir: Path) -> None:
    """Like every folder that is not a study (exit status 2): a description that is too large or
    not UTF-8, a decisions table that is not text; one sentence naming the file."""
    from exo_cli.untrusted import MAX_TOML_BYTES

    out = study_dir / "S"
    r = runner.invoke(
        app, ["study", "init", str(study_dir / "study.toml"), "--out", str(out), "--simulate-subjects", "2"]
    )
    assert r.exit_code == 0, r.output
    desc = out / "dataset_description.json"
    good = desc.read_bytes()
    cases = [
        (desc, b" " * (MAX_TOML_BYTES + 1) + good, "more than the"),
        (desc, b"\xff\xfe" + good, "not a text file"),
        (desc, b"[1, 2", "not a readable JSON file"),
        (out / "decisions.tsv", b"time\tsubject\n\xf9l\n", "not a text file"),
    ]
    for path, data, words in cases:
        desc.write_bytes(good)
        (out / "decisions.tsv").unlink(missing_ok=True)
        path.write_bytes(data)
        s = runner.invoke(app, ["study", "status", str(out)])
        err = s.output.strip().splitlines()
        assert s.exit_code == 2 and len(err) == 1 and str(path) in err[0] and words in err[0], (path, s.output)
