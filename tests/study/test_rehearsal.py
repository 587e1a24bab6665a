"""The rehearsal, small (issue 28; the full one is benchmarks/bench_study.py): 3 conditions
(off, half, full stiffness), simulated subjects, Williams, an MVC trial first: init, run,
analyze; the EMG reduction grows with stiffness in the group means, and the results folder
holds what study.md lists."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
from study_fixtures import PROTOCOL, TINY, study_text
from typer.testing import CliRunner

from exo_cli.cli.main import app

runner = CliRunner()
MVC = PROTOCOL.parent / "mvc.toml"


def test_rehearsal_small(tmp_path: Path) -> None:
    shutil.copy(PROTOCOL, tmp_path / "stoop-8s.toml")
    shutil.copy(MVC, tmp_path / "mvc.toml")
    text = study_text().replace(
        'outcomes = ["tracking.rmse_n", "model.extensor_force_mean_n"]',
        'outcomes = ["emg.mean_pct_mvc@LT_L1_L:cycle", "tracking.rmse_n", "model.extensor_force_mean_n"]',
    )
    text += '\n[mvc]\nprotocol = "mvc.toml"\nset = { "timing.cycles" = 1, "timing.extension_s" = 2.0 }\n'
    (tmp_path / "study.toml").write_text(text)
    assert TINY in text
    S, R = tmp_path / "S", tmp_path / "R"
    r = runner.invoke(app, ["study", "init", str(tmp_path / "study.toml"), "--out", str(S), "--simulate-subjects", "3"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["study", "run", str(S)])
    assert r.exit_code == 0, r.output
    assert "12 trial(s) run, 12 complete" in r.output
    r = runner.invoke(app, ["study", "analyze", str(S), "--out", str(R)])
    assert r.exit_code == 0, r.output
    doc = json.loads((R / "report.json").read_text())
    assert doc["schema"] == "exo-study-analysis/1"
    emg = next(o for o in doc["outcomes"] if o["outcome"] == "emg.mean_pct_mvc@LT_L1_L:cycle")
    assert emg["unit"] == "%MVC" and emg["method"].startswith("rm-ANOVA")
    m = {s["condition"]: s["mean"] for s in emg["summary"]}
    assert m["off"] > m["half"] > m["full"]  # less extensor activity with more stiffness
    assert {(q["a"], q["b"]) for q in emg["pairwise"]} == {("off", "half"), ("off", "full"), ("half", "full")}
    mvm = doc["model_vs_measured"]
    assert {row["condition"] for row in mvm["rows"]} == {"half", "full"} and len(mvm["rows"]) == 6
    assert mvm["agreement"]["bland_altman"]["loa"][0] < mvm["agreement"]["bland_altman"]["loa"][1]
    tidy = pd.read_parquet(R / "tidy.parquet")
    assert set(tidy["subject"]) == {"P01", "P02", "P03"} and set(tidy["condition"]) == {"off", "half", "full"}
    assert (R / "tidy.csv").is_file() and (R / "subject_means.csv").is_file()
    for f in ("figures/emg_envelopes.png", "figures/predicted_vs_measured.png", "figures/means_tracking.rmse_n.png"):
        assert f in doc["figures"] and (R / f).stat().st_size > 1000
    md = (R / "report.md").read_text()
    assert "| emg.mean_pct_mvc@LT_L1_L:cycle | rm-ANOVA" in md and "Bland-Altman" in md
    # a second analyze never writes over the first
    again = runner.invoke(app, ["study", "analyze", str(S), "--out", str(R)])
    assert again.exit_code == 1 and "not empty" in again.output
