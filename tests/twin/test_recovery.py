"""Recovery (issues 12 and 25): plants drawn at random (seeded) across design/plant.md's ranges,
each run closed loop for 10 cycles, the files stripped of /truth and of the plant values,
identified, and the twin judged against its ceiling (design/digital-twin.md, "Fit": the
recording replayed on the true plant's mean, on the same replay). Heavy (a minute or two per
plant on 2 cores): EXO_HEAVY=1. The fast variant is tests/twin/test_twin.py::test_fast_recovery.

The seeds 201-210 were drawn for issue 25 and never used before it (issue 12's were 11-15, the
README's 30-69). Measured 2026-12-22 (the contract's floor, asserted as written): NOT met. Gaps
to the ceiling (the worse of current and velocity) 0.92, 1.09, 0.18, -0.53, 5.37, -0.09, 0.01,
-0.01, -2.34, 4.07: within 1 point on 7, within 2 on 8. Seed 205: its load-cell filter's
estimate, 60.9 Hz [50.7, 73.2] (truth 45.7), lies outside design/plant.md's 20-50 Hz and is
rejected to the nominal 30 Hz as the contract says, which costs 5.4 points of current fit. Seed
210: every value inside its interval, the current 4.1 points below the ceiling (85.4 / 89.5 %,
nominal 84.8): a value held nominal (not drawn into the twin) is the suspect, not yet found.
"At least 90 % wherever the ceiling is 92 % or more" held on all ten; the old "half the
nominal's prediction error" fails on seed 201, whose nominal plant is 4 points from the ceiling
(85.7 / 89.8 %)."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import pytest

from exo_cli.twin.recovery import Case, run_case

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"
SEEDS = tuple(range(201, 211))
SIGNALS = ("motor_current", "motor_velocity")

pytestmark = pytest.mark.skipif(not os.environ.get("EXO_HEAVY"), reason="heavy: set EXO_HEAVY=1")


@pytest.fixture(scope="module")
def cases(tmp_path_factory: pytest.TempPathFactory) -> list[Case]:
    out = [run_case(PROTOCOL, tmp_path_factory.mktemp(f"p{s}"), s) for s in SEEDS]
    print("\nheld-out fit % twin / ceiling (the true plant's mean replayed) / nominal")
    print("(each seed's gap to its ceiling: the worse of current and velocity)")
    for seed, c in zip(SEEDS, out, strict=True):
        row = "  ".join(f"{k} {c.twin_fit[k]:.1f}/{c.ceiling_fit[k]:.1f}/{c.nominal_fit[k]:.1f}" for k in c.twin_fit)
        print(
            f"seed {seed}: {row}  gap {_gap(c):.2f}  RMSE recorded {c.rmse_recorded_n:.2f} N twin "
            f"{c.rmse_twin_n:.2f} N  identify {c.wall_s:.0f} s"
        )
    print("coverage of the 95 % intervals:", _coverage(out))
    return out


def _coverage(cases: list[Case]) -> dict[str, int]:
    inside: Counter[str] = Counter()
    for c in cases:
        for k, ok in c.inside.items():
            inside[k] += int(ok)
    return dict(inside)


@pytest.mark.timeout(7200)
def test_twin_beats_the_nominal_plant(cases: list[Case]) -> None:
    """What holds: the prediction error (100 - fit) of the motor current and velocity at most
    half the nominal plant's ("better than the defaults"); the tracking error and force better
    than nominal; the replayed RMSE within 15 % of the recorded one."""
    for c in cases:
        for sig in ("motor_current", "motor_velocity"):
            assert 100 - c.twin_fit[sig] <= 0.5 * (100 - c.nominal_fit[sig]), (sig, c.twin_fit, c.nominal_fit)
        for sig in ("tracking_error", "force"):
            assert c.twin_fit[sig] > c.nominal_fit[sig], (sig, c.twin_fit, c.nominal_fit)
        assert abs(c.rmse_twin_n - c.rmse_recorded_n) <= 0.15 * c.rmse_recorded_n


@pytest.mark.timeout(7200)
def test_intervals_cover_the_truth(cases: list[Case]) -> None:
    """For every value reported with an interval, the truth inside it in at least 7 of the 10
    (the README's 20 draws, seeds 50-69: 14 of 20 for the damping, 17-20 for the rest)."""
    cov = _coverage(cases)
    assert all(v >= 7 for v in cov.values()), cov


def _gap(c: Case) -> float:
    """How far the twin's held-out fit falls below its ceiling, the worse of current and velocity."""
    return max(c.ceiling_fit[s] - c.twin_fit[s] for s in SIGNALS)


@pytest.mark.timeout(7200)
def test_twin_within_a_point_of_its_ceiling_on_nine_of_ten(cases: list[Case]) -> None:
    gaps = [round(_gap(c), 2) for c in cases]
    assert sum(g <= 1.0 for g in gaps) >= 9, gaps


@pytest.mark.timeout(7200)
def test_twin_within_two_points_of_its_ceiling_on_all(cases: list[Case]) -> None:
    gaps = [round(_gap(c), 2) for c in cases]
    assert all(g <= 2.0 for g in gaps), gaps


@pytest.mark.timeout(7200)
def test_twin_at_90_percent_wherever_the_ceiling_is_92_or_more(cases: list[Case]) -> None:
    for c in cases:
        for sig in SIGNALS:
            if c.ceiling_fit[sig] >= 92.0:
                assert c.twin_fit[sig] >= 90.0, (sig, c.twin_fit, c.ceiling_fit)
