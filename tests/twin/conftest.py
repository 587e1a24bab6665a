"""S1's 4-cycle trial (seed 2) and its ``exo identify --refine 0`` plant file, made once: three
modules (test_twin, test_split_digest, test_cross_check) read the same trial and the same plant
file, and each simulated and identified it again. They are session fixtures, so the modules that
use them share one xdist group (``pytestmark = pytest.mark.xdist_group(S1_TRIAL4_GROUP)``, the
name spelt out in each) to run on one worker; the tests only read the two files (whatever they
write goes into their own folders)."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"
#: the xdist group of the modules that read ``s1_trial4`` / ``s1_plant4``
S1_TRIAL4_GROUP = "twin:S1-4-cycles-seed-2"


@pytest.fixture(scope="session")
def s1_trial4(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """S1, 4 cycles, seed 2, closed loop on the simulated plant: the trial file."""
    from exo_cli.protocol import load_protocol
    from exo_cli.run.session import SessionOptions, run_session

    proto = load_protocol(PROTOCOL)
    res = run_session(proto, [proto.subject("S1")], SessionOptions(cycles=4, out=tmp_path_factory.mktemp("t4"), seed=2))
    return res.outcomes[0].path


@pytest.fixture(scope="session")
def s1_plant4(s1_trial4: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``exo identify TRIAL --out S1.toml --refine 0`` on :func:`s1_trial4` (exit 0)."""
    from exo_cli.cli.main import app

    out = tmp_path_factory.mktemp("pf") / "S1.toml"
    r = CliRunner().invoke(app, ["identify", str(s1_trial4), "--out", str(out), "--refine", "0"])
    assert r.exit_code == 0, r.output
    return out
