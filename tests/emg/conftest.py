"""Simulated trial files with EMG, shared by the tests of this folder (made once per session)."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import pytest

from exo_cli.emg.hook import register_simulated_emg
from exo_cli.protocol.load import protocol_from_table
from exo_cli.run.session import SessionOptions, run_session

ROOT = Path(__file__).resolve().parents[2]


def _protocol(name: str, **changes: Any) -> Any:
    path = ROOT / "protocols" / name
    data = tomllib.loads(path.read_text())
    for dotted, value in changes.items():
        node = data
        *head, last = dotted.split(".")
        for part in head:
            node = node.setdefault(part, {})
        node[last] = value
    return protocol_from_table(data, path.read_text(), path)


def _run(protocol: Any, subject: str, out: Path, cycles: int | None = None) -> Path:
    register_simulated_emg()
    subj = [s for s in protocol.subjects if s.id == subject]
    res = run_session(protocol, subj, SessionOptions(out=out, seed=4, cycles=cycles, force=True))
    return res.outcomes[0].path


@pytest.fixture(scope="session")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("emg")
    mvc = _protocol("mvc.toml", **{"timing.cycles": 2, "timing.extension_s": 4.0})
    data = tomllib.loads((ROOT / "protocols" / "mvc.toml").read_text())
    data["emg"]["channels"] = data["emg"]["channels"][:3]
    data["timing"].update(cycles=1, extension_s=2.0)
    data["name"] = "mvc3"
    three = protocol_from_table(data, "", ROOT / "protocols" / "mvc.toml")
    return {
        "stoop": _run(_protocol("stoop-8s.toml"), "S1", root / "a", cycles=2),
        "mvc": _run(mvc, "S1", root / "a"),
        "mvc_s2": _run(mvc, "S2", root / "b"),
        "mvc_three": _run(three, "S1", root / "c"),
    }


@pytest.fixture(scope="session")
def emg_trial() -> Any:
    """(protocol file name, subject, out folder, **dotted changes) -> a simulated trial file."""

    def make(name: str, subject: str, out: Path, **changes: Any) -> Path:
        return _run(_protocol(name, **changes), subject, out)

    return make
