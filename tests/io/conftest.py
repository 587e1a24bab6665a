"""Fixtures of the import/export tests: one short simulated trial, written once."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def sim_trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A closed-loop simulated trial, 3 cycles (27 000 samples at 1 kHz, /truth included)."""
    from exo_cli.protocol import load_protocol
    from exo_cli.run.session import SessionOptions, run_session

    out = tmp_path_factory.mktemp("io-sim")
    proto = load_protocol(ROOT / "protocols" / "stoop-8s.toml")
    res = run_session(proto, [proto.subject("S1")], SessionOptions(cycles=3, out=out, seed=0))
    return res.outcomes[0].path
