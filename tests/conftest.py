"""Shared fixtures: the bundled protocol and small simulated sessions."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"

os.environ.setdefault("MPLBACKEND", "Agg")
# LSL streams of the tests (every run-trial opens an outlet) are found from this machine only
os.environ.setdefault("LSLAPICFG", str(ROOT / "tests" / "stream" / "lsl_api_local.cfg"))


@pytest.fixture(scope="session")
def protocol_path() -> Path:
    return PROTOCOL


@pytest.fixture(scope="session")
def sim_session(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[Path]]:
    """The paper's session, shortened to 3 cycles, closed and open loop (files on disk)."""
    from exo_cli.protocol import load_protocol
    from exo_cli.run.session import SessionOptions, run_session

    out = tmp_path_factory.mktemp("session")
    proto = load_protocol(PROTOCOL)
    files: dict[str, list[Path]] = {}
    for mode in ("closed-loop", "open-loop"):
        res = run_session(proto, proto.subjects, SessionOptions(mode=mode, cycles=3, out=out, seed=0))
        files[mode] = [o.path for o in res.outcomes]
    return files
