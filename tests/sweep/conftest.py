"""Shared fixtures of the sweep tests: a very short protocol (one 2 s stoop cycle, 2.8 s in
all) so that a thousand simulated runs cost seconds, and a small sweep over it."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
STOOP = ROOT / "protocols" / "stoop-8s.toml"

#: the keys of the short protocol that differ from the bundled one: the timing, and a smaller
#: virtual damping (20 N s/rad at the 4 rad/s of a 1 s bend would exceed the 300 N hard limit)
TINY_KEYS = {
    "cycles": "1",
    "flexion_s": "1.0",
    "extension_s": "1.0",
    "lead_in_s": "0.6",
    "tare_s": "0.1",
    "ramp_s": "0.3",
    "lead_out_s": "0.2",
    "damping_n_s_per_rad": "5.0",
}


def tiny_protocol_text(**replace: str) -> str:
    """The bundled protocol with :data:`TINY_KEYS`; ``replace`` sets other ``key = value``
    lines of the file (each key must occur once)."""
    text = STOOP.read_text(encoding="utf-8")
    for key, value in {**TINY_KEYS, **replace}.items():
        text, n = re.subn(rf"(?m)^{key}\s*=\s*[^#\n]*", f"{key} = {value}", text)
        assert n == 1, key
    return text


SMALL_SPEC = """
name = "small"
protocol = "tiny.toml"
subjects = ["S1", "S3"]
seeds = [0, 5]
batch_size = 4
metrics = ["tracking.rmse_n", "tracking.max_abs_error_n", "hysteresis.loop_area_an_mean",
           "hysteresis.max_branch_gap_a", "hysteresis.higher_branch", "complete_cycles"]

[[parameters]]
path = "plant.cable.mu"
values = [0.05, 0.1, 0.2]

[[parameters]]
name = "gain"
scale = ["controller.pid.kp_rad_s_per_n", "controller.pid.ki_rad_s2_per_n"]
values = [0.7, 1.4]
"""


@pytest.fixture(scope="session")
def tiny_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with ``tiny.toml`` (the short protocol) and ``small.toml`` (3 x 2 points x 2
    subjects x 2 seeds = 24 runs in 6 batches of 4)."""
    d = tmp_path_factory.mktemp("sweep")
    (d / "tiny.toml").write_text(tiny_protocol_text(), encoding="utf-8")
    (d / "small.toml").write_text(SMALL_SPEC, encoding="utf-8")
    return d


@pytest.fixture(scope="session")
def small_reference(tiny_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small sweep run once, uninterrupted, in this process: the table others must equal."""
    from exo_cli.sweep.execute import run_sweep
    from exo_cli.sweep.plan import load_plan

    out = tmp_path_factory.mktemp("reference") / "small.parquet"
    run_sweep(load_plan(tiny_dir / "small.toml"), out, workers=1)
    return out


def rows_of(path: Path) -> Any:
    """A sweep table's rows without its metadata (which holds a creation time)."""
    import pyarrow.parquet as pq

    return pq.read_table(path).replace_schema_metadata(None)
