"""A fast slice of benchmarks/fuzz_readers.py (issue #26): a few mutated files per reader, each
read or refused in one sentence, never a traceback or a warning. The campaign itself (minutes,
10 000+ cases) is the script; this keeps the mutations and the readers in step."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _fuzz() -> ModuleType:
    spec = importlib.util.spec_from_file_location("fuzz_readers", ROOT / "benchmarks" / "fuzz_readers.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["fuzz_readers"] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def fuzz() -> ModuleType:
    return _fuzz()


@pytest.fixture(scope="module")
def seeds(fuzz: ModuleType, tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Path]]:
    out = tmp_path_factory.mktemp("fuzz")
    readers = [r for r in fuzz.READERS if r != "sweep"]  # the sweep seed runs an exo sweep: the script's
    seeds: dict[str, dict[str, Path]] = fuzz.make_seeds(out, readers=readers)
    return seeds


@pytest.mark.parametrize("reader", ["trial", "plant", "csv", "mat5", "mat73", "xdf", "study"])
def test_seed_reads_cleanly(fuzz: ModuleType, seeds: dict[str, dict[str, Path]], reader: str) -> None:
    assert fuzz.run_case(reader, seeds[reader]["file"], seeds[reader], 30.0) == ("ok", "")


def test_fuzz_slice(fuzz: ModuleType, seeds: dict[str, dict[str, Path]], tmp_path: Path) -> None:
    readers = ["trial", "plant", "csv", "mat5", "mat73", "xdf", "study"]
    tally = fuzz.campaign(
        seeds, readers, 90.0, tmp_path, tmp_path / "findings", None, 20.0, base_seed=2026, max_cases=20
    )
    assert all(tally.cases[r] > 0 for r in readers), tally.cases
    assert sum(tally.refused.values()) > 0  # the mutations do reach the readers' refusals
    details = [f"[{f.reader}] {f.kind}: {f.detail[-600:]}\nplan {f.plan[:300]}" for f in tally.findings]
    assert not tally.findings, "\n\n".join(details)


def test_hand_picked_cases(fuzz: ModuleType, seeds: dict[str, dict[str, Path]], tmp_path: Path) -> None:
    """The mutations that found crashes, kept as cases: declared sizes, text in numeric
    attributes, a lying XDF sample count, deep TOML nesting."""
    import shutil

    import h5py

    with h5py.File(seeds["trial"]["file"], "r") as f:
        force = fuzz._walk(f).index("signals/force")
        time = fuzz._walk(f).index("signals/time")
    cases = [
        ("trial", [("declare", force, 10, 0.0)], "chunks they need are in the file"),
        ("trial", [("attr", "rate_hz", 1)], "not a number"),
        ("trial", [("cycle", "float")], "not integers"),
        ("trial", [("events", "huge")], "/events"),
        ("trial", [("dtype", force, "compound")], "not numbers"),
        ("trial", [("dtype", time, "bool")], "holds bool values, not numbers"),  # the final run (seed 92)
    ]
    for reader, ops, expect in cases:
        case = tmp_path / "case.h5"
        shutil.copy(seeds[reader]["file"], case)
        fuzz.apply_h5(case, (ops, []))
        outcome, detail = fuzz.run_case(reader, case, seeds[reader], 30.0)
        assert outcome == "refused" and expect in detail, (ops, outcome, detail)
    xdf = tmp_path / "case.xdf"
    fuzz.apply_xdf(xdf, ([("samples", 2**40)], []))
    outcome, detail = fuzz.run_case("xdf", xdf, seeds["xdf"], 30.0)
    assert outcome == "refused" and "cannot hold them" in detail, detail
    plant = tmp_path / "case.toml"
    shutil.copy(seeds["plant"]["file"], plant)
    fuzz.apply_text(plant, [("nest", 5000)], toml=True)
    outcome, detail = fuzz.run_case("plant", plant, seeds["plant"], 30.0)
    assert outcome == "refused" and "nested too deeply" in detail, detail


def test_cases_the_final_campaign_found(fuzz: ModuleType, seeds: dict[str, dict[str, Path]], tmp_path: Path) -> None:
    """A TOML integer of 400 digits for a float key (OverflowError in float()); a MAT variable of
    1e300 degrees (an overflow warning in the importer's derivative): both one sentence now."""
    import pandas as pd

    plant = tmp_path / "plant.toml"
    text = seeds["plant"]["file"].read_text(encoding="utf-8")
    assert "mu = 0.13" in text
    plant.write_text(text.replace("mu = 0.13", "mu = " + "9" * 400, 1), encoding="utf-8")
    outcome, detail = fuzz.run_case("plant", plant, seeds["plant"], 30.0)
    assert outcome == "refused" and "too large for a float" in detail, detail
    frame = pd.read_csv(seeds["csv"]["file"], comment="#")
    ctx = dict(seeds["mat5"])
    ctx["variables"] = {c: frame[c].to_numpy(dtype=float) for c in frame.columns}
    mat = tmp_path / "big.mat"
    index = sorted(ctx["variables"]).index("imu_pitch_deg")
    fuzz._mutate_mat5(mat, ([("values", index, -1e300, 0.0, 0.1)], []), ctx)
    outcome, detail = fuzz.run_case("mat5", mat, ctx, 30.0)
    assert outcome == "refused" and "beyond 1e12" in detail, detail


def test_study_cases_the_campaign_found(fuzz: ModuleType, seeds: dict[str, dict[str, Path]], tmp_path: Path) -> None:
    """A study folder (exo study status and analyze): text or an array in a trial file's run or
    study_uid attribute, a folder with a trial file's name, a protocol nested too deeply, a
    decisions.tsv that is not UTF-8: each one sentence naming the file."""
    import shutil

    values = fuzz.ATTR_VALUES
    refusals = [
        ([("attr", 0, "run", values.index("aborted"))], "do not match its name"),
        ([("attr", 1, "study_uid", next(i for i, v in enumerate(values) if hasattr(v, "shape")))], "belongs to"),
        ([("file", 0, "dir")], "not a file"),
        ([("text", "protocols/stoop-8s.toml", [("nest", 1207)])], "nested too deeply to be a protocol file"),
        ([("text", "decisions.tsv", [("binary", 0.176, b"\xf9l")])], "decisions.tsv: not a text file"),
    ]
    for ops, expect in refusals:
        case = tmp_path / "case"
        shutil.rmtree(case, ignore_errors=True)
        shutil.copytree(seeds["study"]["file"], case)
        fuzz.apply_study(case, ops)
        outcome, detail = fuzz.run_case("study", case, seeds["study"], 60.0)
        assert outcome == "refused" and expect in detail and "\n" not in detail, (ops, outcome, detail)


@pytest.mark.skipif(not os.environ.get("EXO_HEAVY"), reason="heavy (a full study analysis each): set EXO_HEAVY=1")
def test_study_cases_that_read_on(fuzz: ModuleType, seeds: dict[str, dict[str, Path]], tmp_path: Path) -> None:
    """The study cases that are analysed, not refused (each a full exo study analyze): undecodable
    bytes in a status or a schema, a trial left out (text in its rate), a broken protocol (status:
    time left unknown), a subject missing a condition, every subject in one condition only (the
    mixed model's Hessian is singular): the statistics reported as not computable."""
    import shutil

    values = fuzz.ATTR_VALUES
    # read on: undecodable bytes in a status, a trial the tidy table and the figures leave out
    # (text in its rate), a condition whose protocol no longer resolves (status: time left unknown)
    readable = [
        [("attr", 3, "status", values.index(b"\xff\xfe"))],
        [("trial", 0, ([("attr", "schema", values.index(b"\xff\xfe"))], []))],  # its note in report.md (seed 92)
        [("trial", 0, ([("attr", "rate_hz", values.index(""))], []))],
        [("text", "protocols/stoop-8s.toml", [("delete_line", 0.6047091204127389)]), ("file", 0, "delete")],
    ]
    for ops in readable:
        case = tmp_path / "case"
        shutil.rmtree(case, ignore_errors=True)
        shutil.copytree(seeds["study"]["file"], case)
        fuzz.apply_study(case, ops)
        assert fuzz.run_case("study", case, seeds["study"], 60.0) == ("ok", ""), ops
    from exo_cli.study.status import status_doc

    doc = status_doc(case)  # the last: P01's "off" trial pending, its protocol broken
    assert doc["time_left_s"] is None and any("does not resolve" in n for n in doc["notes"]), doc["notes"]
    from exo_cli.study.analysis import analyze_study

    trials = [p.name for p in fuzz._study_trials(seeds["study"]["file"])]
    assert trials[0].startswith("sub-P01") and "acq-off" in trials[0] and "acq-on" in trials[3], trials
    for drop, method in (([0], "mixed model"), ([0, 3], "mixed model")):  # P01 off; then P02 on too
        case = tmp_path / f"missing{len(drop)}"
        shutil.copytree(seeds["study"]["file"], case)
        for k in sorted(drop, reverse=True):
            fuzz.apply_study(case, [("file", k, "delete")])
        outcome, detail = fuzz.run_case("study", case, seeds["study"], 60.0)
        assert outcome == "ok", (drop, outcome, detail)
        an = analyze_study(case, tmp_path / f"res{len(drop)}", figures=False)
        rmse = next(r for r in an.doc["outcomes"] if r["outcome"] == "tracking.rmse_n")
        assert rmse["method"].startswith(method) and rmse["pairwise"] == [], rmse
        if len(drop) == 2:
            assert rmse["mixed_model"]["p"] is None and "not computable" in rmse["mixed_model"]["note"]
