"""The sweep file is validated like a protocol file: one sentence naming the file and the key,
exit status 2, before anything runs; the plan (points, runs, batches, draws) is deterministic."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.errors import ConfigError
from exo_cli.sweep.plan import load_plan
from exo_cli.sweep.sampling import random_levels
from exo_cli.sweep.spec import SamplingSpec, load_spec

HEAD = 'protocol = "tiny.toml"\n'
GRID = '[[parameters]]\npath = "plant.cable.mu"\nvalues = [0.1, 0.2]\n'

BAD = {
    "unknown key": (HEAD + "batchsize = 10\n" + GRID, "batchsize is not a known key"),
    "unknown key in a parameter": (
        HEAD + '[[parameters]]\npath = "plant.cable.mu"\nstat = 0.1\n',
        "parameters[0].stat is not a known key",
    ),
    "no such path": (
        HEAD + '[[parameters]]\npath = "plant.cable.muu"\nvalues = [0.1]\n',
        "'muu' is not a key of plant.cable",
    ),
    "no such controller key": (
        HEAD + '[[parameters]]\npath = "controller.pid.kp"\nvalues = [1.0]\n',
        "'kp' is not a key of controller.pid",
    ),
    "a table, not a value": (
        HEAD + '[[parameters]]\npath = "plant.cable"\nvalues = [1.0]\n',
        "'plant.cable' is a table, not a value",
    ),
    "out of range": (
        HEAD + '[[parameters]]\npath = "plant.cable.mu"\nvalues = [0.1, 1.5]\n',
        "plant.cable.mu must be at most 1, not 1.5",
    ),
    "wrong type": (
        HEAD + '[[parameters]]\npath = "plant.cable.mu"\nvalues = ["high"]\n',
        'plant.cable.mu must be a number, not "high"',
    ),
    "set again by every subject": (
        HEAD + '[[parameters]]\npath = "plant.cable.sheath_bend_rad"\nvalues = [2.0, 3.0]\n',
        "sweep 'subjects.*.plant.cable.sheath_bend_rad'",
    ),
    "normal without bounds": (
        HEAD + '[sampling]\nsamples = 4\n[[parameters]]\npath = "plant.cable.mu"\n'
        'distribution = "normal"\nmean = 0.1\nsd = 0.02\n',
        "needs low and high bounds",
    ),
    "samples missing": (
        HEAD + '[[parameters]]\npath = "plant.cable.mu"\ndistribution = "uniform"\nlow = 0.05\nhigh = 0.2\n',
        "sampling.samples is missing",
    ),
    "sampling without random parameters": (
        HEAD + "[sampling]\nsamples = 3\n" + GRID,
        "only used with random parameters",
    ),
    "unknown metric": (HEAD + 'metrics = ["tracking.rmse"]\n' + GRID, '"tracking.rmse" is not a metric'),
    "no protocol file": ('protocol = "nope.toml"\n' + GRID, "no such protocol file"),
    "no such subject": (HEAD + 'subjects = ["S9"]\n' + GRID, "no subject 'S9'"),
    "subject path for an unknown subject": (
        HEAD + '[[parameters]]\npath = "subjects.S9.plant.cable.mu"\nvalues = [0.1]\n',
        "no subject 'S9'",
    ),
    "mode twice": (
        HEAD + 'mode = "open-loop"\n[[parameters]]\npath = "controller.mode"\nvalues = ["closed-loop", "open-loop"]\n',
        "which the sweep's mode key also sets",
    ),
    "random over a string": (
        HEAD + '[sampling]\nsamples = 4\n[[parameters]]\npath = "controller.mode"\n'
        'distribution = "uniform"\nlow = 0.0\nhigh = 1.0\n',
        "'controller.mode' takes a string",
    ),
    "values and a range": (
        HEAD + '[[parameters]]\npath = "plant.cable.mu"\nvalues = [0.1]\nstart = 0.1\nstop = 0.2\nnum = 2\n',
        "give exactly one of",
    ),
    "log grid from zero": (
        HEAD + '[[parameters]]\npath = "plant.cable.mu"\nstart = 0.0\nstop = 0.2\nnum = 3\nspacing = "log"\n',
        "greater than 0",
    ),
    "the same value twice": (
        HEAD + GRID + '[[parameters]]\nname = "f"\nscale = ["plant.cable.mu"]\nvalues = [1.0, 2.0]\n',
        "set the same value",
    ),
    "a cross-key rule of the protocol": (
        HEAD + '[[parameters]]\npath = "safety.max_force_n"\nvalues = [400.0, 200.0]\n',
        "safety.force_ref_limit_n must not exceed safety.max_force_n",
    ),
    "memory of one batch": (HEAD + "cycles = 200\nbatch_size = 5000\n" + GRID, "use at most"),
    "not TOML": (HEAD + "[[parameters]\n", "not valid TOML"),
    "replicates and seeds": (HEAD + "replicates = 2\nseeds = [1, 2]\n" + GRID, "replicates or seeds, not both"),
}


def write(folder: Path, tiny_dir: Path, text: str) -> Path:
    (folder / "tiny.toml").write_bytes((tiny_dir / "tiny.toml").read_bytes())
    spec = folder / "spec.toml"
    spec.write_text(text, encoding="utf-8")
    return spec


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_spec_is_one_sentence_naming_file_and_key(case: str, tiny_dir: Path, tmp_path: Path) -> None:
    text, expected = BAD[case]
    spec = write(tmp_path, tiny_dir, text)
    with pytest.raises(ConfigError) as err:
        load_plan(spec)
    message = str(err.value)
    assert expected in message, message
    assert message.startswith(str(spec)) and message.endswith(".") and "\n" not in message
    assert err.value.exit_code == 2


def test_cli_rejects_a_bad_spec_with_exit_2_and_one_line(tiny_dir: Path, tmp_path: Path) -> None:
    spec = write(tmp_path, tiny_dir, BAD["no such path"][0])
    res = CliRunner().invoke(app, ["sweep", str(spec), "--out", str(tmp_path / "x.parquet")])
    assert res.exit_code == 2
    assert res.stderr.startswith("error: ") and res.stderr.count("\n") == 1
    assert "plant.cable.muu" in res.stderr
    assert not (tmp_path / "x.parquet").exists() and not (tmp_path / "x.parquet.parts").exists()


def test_runs_are_points_by_subjects_by_seeds_in_a_fixed_order(tiny_dir: Path) -> None:
    plan = load_plan(tiny_dir / "small.toml")
    assert len(plan.points) == 6 and len(plan.runs) == 24 and [len(b.runs) for b in plan.batches] == [4] * 6
    assert [p.values for p in plan.points[:3]] == [
        {"plant.cable.mu": 0.05, "gain": 0.7},
        {"plant.cable.mu": 0.05, "gain": 1.4},
        {"plant.cable.mu": 0.1, "gain": 0.7},
    ]
    assert [(r.point, r.subject, r.seed) for r in plan.runs[:5]] == [
        (0, "S1", 0),
        (0, "S1", 5),
        (0, "S3", 0),
        (0, "S3", 5),
        (1, "S1", 0),
    ]
    # a scale parameter multiplies the protocol's own values
    ov = plan.points[1].overrides
    assert ov["controller.pid.kp_rad_s_per_n"] == pytest.approx(1.108 * 1.4)
    assert ov["controller.pid.ki_rad_s2_per_n"] == pytest.approx(7.449 * 1.4)
    assert load_plan(tiny_dir / "small.toml").spec_hash == plan.spec_hash


def test_scaling_a_plant_value_scales_each_subjects_own(tiny_dir: Path, tmp_path: Path) -> None:
    spec = write(
        tmp_path,
        tiny_dir,
        HEAD + '[[parameters]]\nname = "bend"\nscale = ["plant.cable.sheath_bend_rad"]\nvalues = [0.5, 2.0]\n',
    )
    plan = load_plan(spec)
    ov = plan.points[1].overrides  # the subjects' bends: 2.8, 3.3, 3.14 rad
    assert ov == pytest.approx(
        {
            "subjects.S1.plant.cable.sheath_bend_rad": 5.6,
            "subjects.S2.plant.cable.sheath_bend_rad": 6.6,
            "subjects.S3.plant.cable.sheath_bend_rad": 6.28,
        }
    )
    proto = plan.loaded.build_protocol(ov)
    assert proto.sim_params["S2"].cable.sheath_bend_rad == pytest.approx(6.6)


def test_swept_timing_never_shares_a_batch(tiny_dir: Path, tmp_path: Path) -> None:
    spec = write(
        tmp_path,
        tiny_dir,
        HEAD + "batch_size = 5\n"
        '[[parameters]]\npath = "timing.cycles"\nvalues = [1, 2]\n'
        + GRID.replace("[[parameters]]\n", "[[parameters]]\n", 1),
    )
    plan = load_plan(spec)
    for batch in plan.batches:
        cycles = {plan.points[r.point].values["timing.cycles"] for r in batch.runs}
        assert len(cycles) == 1
    assert {b.n_ticks for b in plan.batches} == {2800, 4800}


def _param(tiny_dir: Path, tmp_path: Path, table: str, samples: int = 2000, method: str = "random"):  # type: ignore[no-untyped-def]
    spec = write(
        tmp_path,
        tiny_dir,
        HEAD + f'[sampling]\nsamples = {samples}\nseed = 3\nmethod = "{method}"\n[[parameters]]\n' + table,
    )
    return load_spec(spec).parameters[0]


def test_random_draws_are_seeded_and_within_bounds(tiny_dir: Path, tmp_path: Path) -> None:
    p = _param(
        tiny_dir,
        tmp_path,
        'path = "plant.cable.mu"\ndistribution = "normal"\nmean = 0.1\nsd = 0.05\nlow = 0.05\nhigh = 0.3\n',
    )
    a = np.array(random_levels([p], SamplingSpec(samples=4000, seed=3)))[:, 0]
    b = np.array(random_levels([p], SamplingSpec(samples=4000, seed=3)))[:, 0]
    c = np.array(random_levels([p], SamplingSpec(samples=4000, seed=4)))[:, 0]
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a.min() >= 0.05 and a.max() <= 0.3
    # truncated normal N(0.1, 0.05) on [0.05, 0.3] (one sd below, four above): mean 0.1 + 0.05 * 0.2876
    assert a.mean() == pytest.approx(0.1 + 0.05 * 0.2876, abs=0.002)
    lu = _param(
        tiny_dir, tmp_path, 'path = "plant.imu.latency_s"\ndistribution = "log-uniform"\nlow = 0.001\nhigh = 0.1\n'
    )
    x = np.array(random_levels([lu], SamplingSpec(samples=4000, seed=3)))[:, 0]
    assert x.min() >= 0.001 and x.max() <= 0.1
    assert np.median(x) == pytest.approx(0.01, rel=0.1)  # the geometric mean of the bounds


def test_latin_hypercube_puts_one_draw_in_each_slice(tiny_dir: Path, tmp_path: Path) -> None:
    p = _param(tiny_dir, tmp_path, 'path = "plant.cable.mu"\ndistribution = "uniform"\nlow = 0.0\nhigh = 0.2\n')
    n = 50
    x = np.array(random_levels([p], SamplingSpec(samples=n, seed=1, method="latin-hypercube")))[:, 0]
    assert sorted(np.floor(x / 0.2 * n).astype(int).tolist()) == list(range(n))


def test_integer_keys_get_integer_draws(tiny_dir: Path, tmp_path: Path) -> None:
    p = _param(
        tiny_dir, tmp_path, 'path = "plant.load_cell.resolution_bits"\ndistribution = "uniform"\nlow = 12\nhigh = 16\n'
    )
    x = [v[0] for v in random_levels([p], SamplingSpec(samples=200, seed=0))]
    assert all(isinstance(v, int) for v in x) and set(x) == {12, 13, 14, 15, 16}


def test_example_sweeps_are_valid(tmp_path: Path) -> None:
    root = Path(__file__).resolve().parents[2] / "protocols"
    friction = load_plan(root / "sweep-friction.toml")
    assert len(friction.runs) == 6 * 5 * 3 * 2
    assert [p.column for p in friction.loaded.parameters] == ["plant.cable.mu", "pid_gain_scale"]
    routing = load_plan(root / "sweep-routing-latency.toml")
    assert len(routing.runs) == 200 * 3
    noise = [p.values["plant.load_cell.noise_rms_n"] for p in routing.points]
    assert min(noise) >= 0.1 and max(noise) <= 0.5 and not math.isclose(min(noise), max(noise))
