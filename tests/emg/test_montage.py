"""The [emg] montage and the protocol kind "mvc" in the protocol schema."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from exo_cli.errors import ConfigError
from exo_cli.protocol.load import load_protocol, protocol_from_table

ROOT = Path(__file__).resolve().parents[2]
STOOP = ROOT / "protocols" / "stoop-8s.toml"
MVC = ROOT / "protocols" / "mvc.toml"


def _table(path: Path) -> dict:
    return tomllib.loads(path.read_text())


def test_shipped_montages() -> None:
    for path in (STOOP, MVC):
        p = load_protocol(path)
        assert p.body.emg.labels == ("LT_L1_L", "LT_L1_R", "IL_L3_L", "IL_L3_R")
        muscles = {(c.muscle, c.level) for c in p.body.emg.channels}
        assert muscles == {("longissimus thoracis", "L1"), ("iliocostalis lumborum", "L3")}
        assert {c.side for c in p.body.emg.channels} == {"left", "right"}
    mvc = load_protocol(MVC).body
    assert mvc.kind == "mvc" and load_protocol(STOOP).body.kind == "trial"
    assert mvc.timing.cycles == 3 and mvc.timing.flexion_s == 5.0 and mvc.timing.cycle_s == 60.0
    assert all(s.motion.kind == "stand" for s in mvc.subjects)


def _with_channels(channels: list[dict]) -> dict:
    data = _table(STOOP)
    data["emg"] = {"channels": channels}
    return data


def test_duplicate_label_is_one_sentence() -> None:
    ch = {"label": "LT_L1_L", "muscle": "longissimus thoracis", "side": "left", "level": "L1"}
    with pytest.raises(ConfigError) as err:
        protocol_from_table(_with_channels([ch, {**ch, "side": "right"}]), "", STOOP)
    msg = str(err.value)
    assert "duplicate label 'LT_L1_L'" in msg and str(STOOP) in msg and msg.count(".") >= 1
    assert "\n" not in msg


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"musle": "longissimus thoracis"}, "emg.channels[0].musle is not a known key"),
        ({"side": "middle"}, 'emg.channels[0].side must be one of "left", "right"'),
        ({"level": "L9"}, "must be a vertebra"),
        ({"muscle": " "}, "muscle of channel 'X' is missing"),
        ({"label": "my name"}, "label must be a non-empty name"),
    ],
)
def test_bad_channel_is_one_sentence(change: dict, words: str) -> None:
    ch = {"label": "X", "muscle": "multifidus", "side": "left", "level": "L5", **change}
    with pytest.raises(ConfigError) as err:
        protocol_from_table(_with_channels([ch]), "", STOOP)
    assert words in str(err.value), str(err.value)


def test_mvc_needs_montage_and_standing_subject() -> None:
    data = _table(MVC)
    del data["emg"]
    with pytest.raises(ConfigError, match="needs an \\[emg\\] montage"):
        protocol_from_table(data, "", MVC)
    data = _table(MVC)
    data["subjects"][0]["motion"] = {"kind": "stoop"}
    with pytest.raises(ConfigError, match=r'motion\.kind must be "stand"'):
        protocol_from_table(data, "", MVC)


def _cli(*args: str) -> object:
    from typer.testing import CliRunner

    from exo_cli.cli.main import app

    return CliRunner().invoke(app, list(args))


def test_run_trial_refuses_a_bad_montage_in_one_sentence(tmp_path: Path) -> None:
    text = STOOP.read_text()
    dup = tmp_path / "dup.toml"
    dup.write_text(text.replace('label = "LT_L1_R"', 'label = "LT_L1_L"'))
    typo = tmp_path / "typo.toml"
    typo.write_text(text.replace('muscle = "iliocostalis lumborum"', 'musle = "iliocostalis lumborum"', 1))
    for path, words in ((dup, "duplicate label 'LT_L1_L'"), (typo, "emg.channels[2].musle is not a known key")):
        out = tmp_path / f"out-{path.stem}"
        res = _cli("run-trial", str(path), "-s", "S1", "-o", str(out), "-q", "--no-stream")
        lines = [x for x in res.output.splitlines() if x.strip()]  # type: ignore[attr-defined]
        assert res.exit_code == 2 and len(lines) == 1 and words in lines[0] and str(path) in lines[0], res.output  # type: ignore[attr-defined]
        assert not out.exists()
