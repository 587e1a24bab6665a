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
from exo_cli.protocol import load_protocol
from exo_cli.run.session import SessionOptions, run_session

ROOT = Path(__file__).resolve().parents[2]
#: taken at 55277d8 with the same trial (S1, 4 cycles, seed 2) and ``exo identify --refine 0``;
#: retaken when the load-cell fit's in-trial Welch bins were weighted as n / 256 ordinates, not
#: n / 128 (issue 25: half-overlapping segments counted every sample twice)
PLANT_FILE_DIGEST = "dba30345222755d383a27c513b0331a54559130f7af9e86dbd5e699d7ef52810"
ANALYSIS_DIGEST = "41522da837f5a1df5abc2675ad7631c48bb1dc78eed81954309eab770030df69"
PRINT = bool(os.environ.get("EXO_PRINT_DIGESTS"))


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
def trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    proto = load_protocol(ROOT / "protocols" / "stoop-8s.toml")
    res = run_session(proto, [proto.subject("S1")], SessionOptions(cycles=4, out=tmp_path_factory.mktemp("t"), seed=2))
    return res.outcomes[0].path


def test_plant_file_identified_as_before_the_split(trial: Path, tmp_path: Path) -> None:
    pf = tmp_path / "p.toml"
    r = CliRunner().invoke(app, ["identify", str(trial), "--out", str(pf), "--refine", "0"])
    assert r.exit_code == 0, r.output
    doc = tomllib.loads(pf.read_text())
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
