"""--plant-params: plant files over a protocol's plant, per subject or for all."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from exo_cli.errors import ConfigError
from exo_cli.protocol import load_protocol
from exo_cli.protocol.plant_files import parse_plant_params, protocol_with_plant_files


def _plant_file(path: Path, body: str) -> Path:
    path.write_text(f'schema = "exo-plant/1"\n\n[plant]\n{body}\n')
    return path


def test_parse_bare_and_per_subject(tmp_path: Path) -> None:
    assert parse_plant_params(["a.toml", "S2=b.toml"]) == {None: Path("a.toml"), "S2": Path("b.toml")}
    odd = tmp_path / "x=y.toml"  # an existing file whose name has '=' is a path
    odd.write_text("")
    assert parse_plant_params([str(odd)]) == {None: odd}
    with pytest.raises(ConfigError, match="twice for subject S2"):
        parse_plant_params(["S2=a.toml", "S2=b.toml"])
    with pytest.raises(ConfigError, match="twice for every subject"):
        parse_plant_params(["a.toml", "b.toml"])


def test_the_file_wins_over_protocol_and_subject(protocol_path: Path, tmp_path: Path) -> None:
    """S1 sets interface.stiffness_scale = 0.8 itself; the bare file sets 0.5 for everyone,
    S2's own file 1.7 (it wins over the bare one); keys the files do not set stay."""
    base = load_protocol(protocol_path)
    everyone = _plant_file(tmp_path / "all.toml", "interface.stiffness_scale = 0.5\ncable.mu = 0.15")
    s2 = _plant_file(tmp_path / "s2.toml", "interface.stiffness_scale = 1.7")
    proto = protocol_with_plant_files(protocol_path, [str(everyone), f"S2={s2}"])
    assert base.sim_params["S1"].interface.stiffness_scale == 0.8
    assert proto.sim_params["S1"].interface.stiffness_scale == 0.5
    assert proto.sim_params["S3"].interface.stiffness_scale == 0.5
    assert proto.sim_params["S2"].interface.stiffness_scale == 1.7
    assert proto.sim_params["S1"].cable.mu == 0.15
    assert proto.sim_params["S2"].cable.mu == base.sim_params["S2"].cable.mu  # S2's file is silent on mu
    assert proto.sim_params["S1"].interface.bending_ratio == base.sim_params["S1"].interface.bending_ratio
    sha = hashlib.sha256(s2.read_bytes()).hexdigest()
    assert proto.plant_files["S2"] == {"path": str(s2), "sha256": sha}
    assert proto.plant_files["S1"]["path"] == str(everyone)
    # only one subject named: the others keep the protocol's plant
    only = protocol_with_plant_files(protocol_path, [f"S2={s2}"])
    assert only.sim_params["S1"] == base.sim_params["S1"]
    assert set(only.plant_files) == {"S2"}


@pytest.mark.parametrize(
    ("spec", "body", "message"),
    [
        ("S9={f}", "cable.mu = 0.1", r"--plant-params S9=\.\.\.: the protocol has no subject 'S9'"),
        ("{f}", "interface.stiffness_scale = 50", r"bad\.toml: plant\.interface\.stiffness_scale must be at most 10"),
        ("{f}", "cable.friction = 0.1", r"bad\.toml: .*cable\.friction"),
        ("{missing}", "", r"no such plant file"),
    ],
)
def test_a_bad_plant_file_is_one_sentence(
    protocol_path: Path, tmp_path: Path, spec: str, body: str, message: str
) -> None:
    f = _plant_file(tmp_path / "bad.toml", body)
    with pytest.raises(ConfigError, match=message) as err:
        protocol_with_plant_files(protocol_path, [spec.format(f=f, missing=tmp_path / "none.toml")])
    assert err.value.exit_code == 2
    assert "\n" not in str(err.value)
