"""Recovery (issues 12 and 25): plants drawn at random (seeded) across design/plant.md's ranges,
each run closed loop for 10 cycles, the files stripped of /truth and of the plant values,
identified, and the twin judged against its ceiling (design/digital-twin.md, "Fit": the
recording replayed on the true plant's mean, on the same replay). Heavy (a minute or two per
plant on 2 cores): EXO_HEAVY=1. The fast variant is tests/twin/test_twin.py::test_fast_recovery.

The seeds 201-210 were drawn for issue 25 and never used before it (issue 12's were 11-15, the
README's 30-69). Measured 2026-12-22 (the contract's floor, asserted as written): NOT met, 10 min
on 2 cores. Held-out fit % twin / ceiling / nominal, current and velocity; the gap is the worse of
the two; "sampled" is the true plant at the training cycles' mean sheath bend (x its mean), not
judged:

    seed  current            velocity      gap    sampled     bend
    201   88.9 / 89.8 / 85.7  95.6 / 95.8   0.92   89.0 / 95.6  x1.018
    202   90.6 / 91.6 / 68.4  96.8 / 97.1   1.09   90.5 / 96.8  x0.970
    203   93.9 / 94.1 / 56.2  96.0 / 96.2   0.18   93.8 / 96.0  x0.993
    204   88.7 / 87.9 / 62.0  95.5 / 95.0  -0.56   88.8 / 95.7  x1.042
    205   78.9 / 84.2 / 41.8  86.7 / 89.8   5.37   80.2 / 86.9  x1.047
    206   91.7 / 91.3 / 54.0  96.3 / 96.2  -0.10   91.9 / 96.4  x1.028
    207   93.4 / 93.0 / 89.0  97.3 / 97.3   0.02   93.5 / 97.4  x0.983
    208   95.2 / 93.6 / 49.4  97.6 / 97.6  -0.01   95.3 / 97.8  x1.074
    209   94.7 / 91.3 / 53.4  96.1 / 93.8  -2.33   95.0 / 96.9  x1.072
    210   85.4 / 89.5 / 84.8  94.7 / 95.9   4.10   85.7 / 95.2  x1.070

Within 1 point on 7, within 2 on 8. Seeds 205 and 210 (benchmarks/twin_gap.py): the twin's
transmission is the training cycles' own (mu Theta 0.588 and 0.509 against their mean 0.582 and
0.507; the plant's 0.556 and 0.473: each cycle draws its bend +-20 %, and cycles 0-6 drew 4.7 %
and 7.0 % above the mean, the held-out 7-9 15 % and 11 % below). The true transmission put into
the twin closes 4.9 of seed 205's 5.4 points and 4.0 of seed 210's 4.1; no value held nominal
does (the true viscous friction, IMU latency or current loop in the replay closes at most 0.2 on
either; the true viscous friction widens the gap, in the replay and, on seed 210, in
identification: 7.3 points). Seed 205's load-cell filter (58 Hz [47, 71], truth 45.7, outside 20-50 Hz,
kept nominal) costs 0.1 point of current and 0.7 of velocity. Against "sampled", the gap is at
most 1.35 (seed 205) and within 1 point on 9. "At least 90 % wherever the ceiling is 92 % or
more" held on all ten; the old "half the nominal's prediction error" fails on seed 201, whose
nominal plant is 4 points from the ceiling (85.7 / 89.8 %). Interval coverage: at least 7 of 10
for every value (the damping and the load cell's two: 7)."""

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
    print("(each seed's gap to its ceiling: the worse of current and velocity; beside it, not judged, the")
    print("true plant at the training cycles' mean sheath bend, and that mean over the plant's)")
    for seed, c in zip(SEEDS, out, strict=True):
        row = "  ".join(f"{k} {c.twin_fit[k]:.1f}/{c.ceiling_fit[k]:.1f}/{c.nominal_fit[k]:.1f}" for k in c.twin_fit)
        sampled = "/".join(f"{c.sampled_ceiling_fit[k]:.1f}" for k in SIGNALS)
        print(
            f"seed {seed}: {row}  gap {_gap(c):.2f}  RMSE recorded {c.rmse_recorded_n:.2f} N twin "
            f"{c.rmse_twin_n:.2f} N  identify {c.wall_s:.0f} s  sampled ceiling {sampled} "
            f"(bend x{c.train_bend_factor:.3f})"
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
