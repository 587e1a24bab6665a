"""A run inside a batch of 1000 gives the metrics of ``exo run-trial`` on a protocol file that
states the same parameters, for the same subject and seed (to 1e-9 relative)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pyarrow.parquet as pq
from conftest import tiny_protocol_text
from typer.testing import CliRunner

from exo_cli.analysis import analyze_files
from exo_cli.cli.main import app
from exo_cli.sweep.execute import run_sweep
from exo_cli.sweep.plan import load_plan
from exo_cli.sweep.spec import metric_value
from exo_cli.trial.reader import load_trial

KP, KI = 1.108, 7.449  # the bundled protocol's PID gains
METRICS = [
    "tracking.rmse_n",
    "tracking.mae_n",
    "tracking.max_abs_error_n",
    "tracking.bias_n",
    "tracking.peak_ref_n",
    "linearity.force.slope_n",
    "linearity.force.r2",
    "linearity.slope_ratio",
    "hysteresis.loop_area_an_mean",
    "hysteresis.max_branch_gap_a",
    "hysteresis.branch_ratio",
    "hysteresis.higher_branch",
    "complete_cycles",
]

SPEC = f"""
protocol = "tiny.toml"
subjects = ["S1", "S3"]
replicates = 10
batch_size = 1000
metrics = {METRICS!r}

[[parameters]]
path = "plant.cable.mu"
values = [0.02, 0.04, 0.06, 0.08, 0.10, 0.12, 0.14, 0.16, 0.18, 0.20]

[[parameters]]
name = "gain"
scale = ["controller.pid.kp_rad_s_per_n", "controller.pid.ki_rad_s2_per_n"]
values = [0.5, 0.8, 1.0, 1.3, 2.0]
"""


def protocol_file(path: Path, mu: float, gain: float) -> Path:
    """The short protocol with these values written in the file itself (not as overrides)."""
    text = tiny_protocol_text(kp_rad_s_per_n=repr(KP * gain), ki_rad_s2_per_n=repr(KI * gain))
    text, n = re.subn(r"(?m)^\[plant\]\n", f"[plant]\ncable.mu = {mu!r}\n", text)
    assert n == 1
    path.write_text(text, encoding="utf-8")
    return path


def close(a: object, b: object) -> bool:
    if a is None or b is None or (isinstance(a, float) and math.isnan(a)):
        return (a is None or math.isnan(a)) and b is None  # type: ignore[arg-type]
    if isinstance(a, float) or isinstance(b, float):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)  # type: ignore[arg-type]
    return a == b


def test_a_run_in_a_batch_of_1000_equals_run_trial(tmp_path: Path) -> None:
    (tmp_path / "tiny.toml").write_text(tiny_protocol_text(), encoding="utf-8")
    spec = tmp_path / "thousand.toml"
    spec.write_text(SPEC, encoding="utf-8")
    plan = load_plan(spec)
    assert [len(b.runs) for b in plan.batches] == [1000]  # one batch of 1000
    out = tmp_path / "thousand.parquet"
    run_sweep(plan, out, workers=1)
    frame = pq.read_table(out).to_pandas()
    assert len(frame) == 1000 and (frame["status"] == "complete").mean() > 0.8
    # first, middle (the other subject) and last members of the batch, and a safety-stopped one
    aborted = frame.loc[frame["status"] != "complete", "run"].tolist()
    for run in (0, 517, 999, *aborted[:1]):
        row = frame.loc[frame["run"] == run].iloc[0]
        proto = protocol_file(tmp_path / f"run{run}.toml", float(row["plant.cable.mu"]), float(row["gain"]))
        trials = tmp_path / f"trials{run}"
        res = CliRunner().invoke(
            app,
            [
                "run-trial",
                str(proto),
                "--subject",
                str(row["subject"]),
                "--seed",
                str(int(row["seed"])),
                "--out",
                str(trials),
                "--quiet",
            ],
        )
        assert res.exit_code == (0 if row["status"] == "complete" else 3), res.output  # 3: a safety stop
        (path,) = sorted(trials.glob("*.h5"))
        doc = analyze_files([path])
        file_doc = doc["files"][0] if doc["files"] else {}
        assert row["status"] == load_trial(path).status
        assert row["abort_reason"] == load_trial(path).attrs["abort_reason"]
        for m in METRICS:
            assert close(row[m], metric_value(file_doc, m)), (run, m, row[m], metric_value(file_doc, m))
        # the comparison can fail: the next seed of the same point gives other numbers
        if row["status"] == "complete":
            other = frame.loc[
                (frame["point"] == row["point"]) & (frame["subject"] == row["subject"]) & (frame["seed"] != row["seed"])
            ].iloc[0]
            assert not close(other["tracking.rmse_n"], file_doc["tracking"]["rmse_n"])
