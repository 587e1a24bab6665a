"""Recovery (issue 12, "What it must show"): plants drawn at random (seeded) across
design/plant.md's ranges, each run closed loop for 10 cycles, the files stripped of /truth and
of the plant values, identified; the true lumped quantities and parameters inside their
reported 95 % intervals in at least 4 of 5, and the twin predicting the held-out cycles better
than the nominal plant. Heavy (about a minute per plant on 2 idle cores): set EXO_HEAVY=1."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import pytest

from exo_cli.twin.recovery import run_case

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"
SEEDS = (11, 12, 13, 14, 15)

pytestmark = pytest.mark.skipif(not os.environ.get("EXO_HEAVY"), reason="heavy: set EXO_HEAVY=1")


@pytest.mark.timeout(1800)
def test_recovery_of_five_random_plants(tmp_path: Path) -> None:
    cases = [run_case(PROTOCOL, tmp_path / f"p{s}", s) for s in SEEDS]
    inside: Counter[str] = Counter()
    seen: Counter[str] = Counter()
    for c in cases:
        for k, ok in c.inside.items():
            seen[k] += 1
            inside[k] += int(ok)
    missed = {k: f"{inside[k]}/{seen[k]}" for k in seen if inside[k] < 4}
    for c in cases:
        for sig in ("motor_current", "motor_velocity"):
            assert 100 - c.twin_fit[sig] <= 0.5 * (100 - c.nominal_fit[sig]), (sig, c.twin_fit, c.nominal_fit)
            assert c.twin_fit[sig] >= 90.0, (sig, c.twin_fit)
        assert abs(c.rmse_twin_n - c.rmse_recorded_n) <= 0.15 * c.rmse_recorded_n
    assert not missed, f"true value outside the 95 % interval too often: {missed}"
