"""`exo reproduce`, the README's first command, end to end (short: 2 cycles, PNG only): exit 0,
the report beside the paper's values, every figure that has its inputs drawn, and the figures
that need other inputs (bench trials, a replay) skipped with the reason, never an error."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from exo_cli.cli.main import app


def test_reproduce_runs_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "reproduce"
    res = CliRunner().invoke(app, ["reproduce", "--out", str(out), "--cycles", "2", "--format", "png"])
    assert res.exit_code == 0, res.output
    assert "Traceback" not in res.output
    for name in ("report.md", "report.json"):
        assert (out / name).stat().st_size > 0
    report = json.loads((out / "report.json").read_text())
    assert report  # computed values beside the paper's
    figures = {p.stem for p in (out / "figures").glob("*.png")}
    assert {"fig11", "fig12", "fig13", "tracking_comparison", "fig10", "fig6"} <= figures
    # figures whose inputs a stoop session does not have are left out, not drawn empty
    assert not figures & {"bench_bode", "bench_steps", "replay_cycle", "replay_fig11"}
