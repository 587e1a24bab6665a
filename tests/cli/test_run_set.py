"""``exo run-trial --set KEY=VALUE``: protocol overrides for one run (TOML values), validated like
the file: a bad key or value is one sentence and exit status 2, before anything runs."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.errors import ConfigError
from exo_cli.protocol.overrides import parse_assignments

PROTOCOL = Path(__file__).resolve().parents[2] / "protocols" / "stoop-8s.toml"


def test_values_are_read_as_toml() -> None:
    got = parse_assignments(["timing.rest_s=10", "timing.block_cycles = 50", "a.b=true", 'c.d="sine"', "e.f=sine"])
    assert got == {"timing.rest_s": 10, "timing.block_cycles": 50, "a.b": True, "c.d": "sine", "e.f": "sine"}
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_assignments(["timing.rest_s"])


@pytest.mark.parametrize(
    ("sets", "words"),
    [
        (["timing.block_cycles=5"], "timing.block_cycles and timing.rest_s go together"),
        (["timing.block_cycles=5", "timing.rest_s=3"], "timing.rest_s must be at least 6.5 s"),
        (["timing.bogus=1"], "bogus"),
        (["controller.pid.min_tension_n=3"], "min_tension_n must be above safety.slack_force_n"),
        (["timing.rest_s"], "KEY=VALUE"),
    ],
)
def test_bad_overrides_are_one_sentence_and_exit_2(sets: list[str], words: str, tmp_path: Path) -> None:
    args = ["run-trial", str(PROTOCOL), "-s", "S1", "--cycles", "10", "-o", str(tmp_path), "-q"]
    for s in sets:
        args += ["--set", s]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2, res.output
    assert words in res.output and "Traceback" not in res.output
    assert not list(tmp_path.iterdir())
