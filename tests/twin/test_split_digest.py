"""Byte-for-byte behaviour across the module splits of issue #31: the plant file identified from
a fixed trial and that trial's analysis JSON hash the same as at 55277d8, the commit before
``twin/identify.py`` (72bfc13) and ``trial/writer.py`` (6516c7a) were split by stage and concern.
(Trial files themselves: tests/run/test_session_digest.py.) A deliberate change to
identification or to the analysis changes a digest: print the new ones with
``EXO_PRINT_DIGESTS=1`` and say why in the commit."""

from __future__ import annotations

import hashlib
import json
import os
import tomllib
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app

#: taken at 55277d8 with the same trial (S1, 4 cycles, seed 2) and ``exo identify --refine 0``;
#: retaken when the load-cell fit's in-trial Welch bins were weighted as n / 256 ordinates, not
#: n / 128 (issue 25: half-overlapping segments counted every sample twice)
PLANT_FILE_DIGEST = "dba30345222755d383a27c513b0331a54559130f7af9e86dbd5e699d7ef52810"
ANALYSIS_DIGEST = "41522da837f5a1df5abc2675ad7631c48bb1dc78eed81954309eab770030df69"
PRINT = bool(os.environ.get("EXO_PRINT_DIGESTS"))
#: reads tests/twin/conftest.py's s1_trial4 and s1_plant4 (session fixtures) with the modules that share them
pytestmark = pytest.mark.xdist_group("twin:S1-4-cycles-seed-2")


def _digest(doc: Any) -> str:
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def _strip(x: Any) -> Any:
    """Without what differs between two runs of the same trial (paths, the version)."""
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k not in ("path", "software_version")}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


@pytest.fixture(scope="module")
def trial(s1_trial4: Path) -> Path:
    """S1, 4 cycles, seed 2 (tests/twin/conftest.py: made once for the modules that read it)."""
    return s1_trial4


def test_plant_file_identified_as_before_the_split(s1_plant4: Path) -> None:
    """``exo identify TRIAL --out p.toml --refine 0`` on that trial (conftest's s1_plant4: exit 0)."""
    doc = tomllib.loads(s1_plant4.read_text())
    for key in ("created_utc", "software_version", "sources"):  # sources: the trial's sha256 holds its time
        doc.pop(key, None)
    if PRINT:
        print("plant file", _digest(doc))
    assert _digest(doc) == PLANT_FILE_DIGEST


def test_analysis_json_as_before_the_split(trial: Path) -> None:
    r = CliRunner().invoke(app, ["analyze", str(trial), "--json"])
    assert r.exit_code == 0, r.output
    doc = _strip(json.loads(r.stdout))
    if PRINT:
        print("analysis", _digest(doc))
    assert _digest(doc) == ANALYSIS_DIGEST


def test_the_digest_sees_one_changed_value() -> None:
    doc = {"plant": {"cable": {"mu": 0.13}}}
    assert _digest(doc) != _digest({"plant": {"cable": {"mu": 0.13000000000000003}}})
