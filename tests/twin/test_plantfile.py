"""The exo-plant/1 file: round trip, validation through the [plant] table's rules, no overwrite."""

from __future__ import annotations

from pathlib import Path

import pytest

from exo_cli.errors import ConfigError, OutputExistsError
from exo_cli.twin.plantfile import (
    Estimate,
    Fit,
    Lumped,
    PlantFile,
    Source,
    flatten,
    load_plant_file,
    nest,
    plant_file_text,
    write_plant_file,
)

SHA = "ab" * 32


def example() -> PlantFile:
    return PlantFile(
        plant={"cable": {"mu": 0.13, "stiffness_n_per_m": 35000.0}, "interface": {"stiffness_scale": 1.4}},
        parameters={
            "cable.mu": Estimate(0.13, 0.11, 0.15, "regression: current vs force", assumed="gear efficiencies nominal"),
            "interface.stiffness_scale": Estimate(1.4, 1.2, 1.6, "least squares on the training cycles"),
            "drive.current_bandwidth_hz": Estimate(2000.0),
        },
        lumped={"transmission_driving": Lumped(1.2, 1.1, 1.3, "regression", unit="1", meaning="motor / exo force")},
        fit=Fit(cycles=(1, 3), twin={"motor_current": 95.0}, nominal={"motor_current": 60.0}),
        sources=(Source("S1.h5", SHA, (0, 2, 4)),),
        software_version="0.1.0",
        created_utc="2026-12-14T00:00:00Z",
        notes='a "quoted" note',
    )


def test_round_trip(tmp_path: Path) -> None:
    pf = example()
    path = write_plant_file(tmp_path / "p.toml", pf)
    back = load_plant_file(path)
    assert back == pf
    assert back.sim_params().cable.mu == pytest.approx(0.13)
    assert back.sim_params().interface.stiffness_scale == pytest.approx(1.4)
    # silent keys keep their defaults
    assert back.sim_params().motor.gear_ratio == 36.0
    assert set(back.identifiable()) == {"cable.mu", "interface.stiffness_scale"}
    assert back.parameters["cable.mu"].contains(0.12)
    assert not back.parameters["cable.mu"].contains(0.2)
    assert not back.parameters["drive.current_bandwidth_hz"].contains(2000.0)


def test_flatten_nest() -> None:
    t = {"cable": {"mu": 0.1, "pretension_n": 5.0}, "motor": {"gear_ratio": 36.0}}
    assert flatten(t) == {"cable.mu": 0.1, "cable.pretension_n": 5.0, "motor.gear_ratio": 36.0}
    assert nest(flatten(t)) == t


def test_never_overwrites(tmp_path: Path) -> None:
    path = tmp_path / "p.toml"
    path.write_text("keep me")
    with pytest.raises(OutputExistsError, match="not overwritten"):
        write_plant_file(path, example())
    assert path.read_text() == "keep me"
    write_plant_file(path, example(), overwrite=True)
    assert load_plant_file(path) == example()
    assert [p.name for p in tmp_path.iterdir()] == ["p.toml"]  # no temporary left


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return path


GOOD = plant_file_text(example())


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t.replace("mu = 0.13", "mu = 3.0"), r"bad.toml: plant.cable.mu must be at most 1, not 3"),
        (lambda t: t.replace("mu = 0.13", "muu = 0.13"), r"bad.toml: plant.cable.muu is not a known key"),
        (lambda t: t.replace("mu = 0.13", 'mu = "low"'), r"bad.toml: plant.cable.mu must be a number"),
        (
            lambda t: t.replace("stiffness_scale = 1.4", "stiffness_scale = 50.0"),
            r"plant.interface.stiffness_scale must be at most 10",
        ),
        (
            lambda t: t.replace('schema = "exo-plant/1"', 'schema = "exo-trial/1"'),
            r"bad.toml: schema must be 'exo-plant/1'",
        ),
        (lambda t: "extra = 1\n" + t, r"bad.toml: extra is not a known key"),
        (
            lambda t: t.replace('[identification.parameters."cable.mu"]', '[identification.parameters."cable.nu"]'),
            r"cable.nu.*is not a parameter of the plant",
        ),
        (lambda t: t.replace("ci95_low = 0.11", "ci95_low = 0.2"), r"ci95_low \(0.2\) must not exceed ci95_high"),
        (lambda t: t.replace("ci95_low = 0.11\n", ""), r"must give both ci95_low and ci95_high"),
        (lambda t: t.replace("ab" * 32, "xyz"), r"sources\[0\].sha256 must be 64 lowercase hex digits"),
        (lambda t: t.replace("cycles_used = [0, 2, 4]", "cycles_used = [-1]"), r"cycles_used must hold cycle numbers"),
        (
            lambda t: t.replace("[plant.cable]", "[plantx.cable]").replace("[plant.interface]", "[plantx.interface]"),
            r"plantx is not a known key",
        ),
        (
            lambda t: t.replace("motor_current = 95.0", "motor_torque = 95.0"),
            r"identification.fit.twin.motor_torque is not a known key",
        ),
        (lambda t: t.replace("[plant", "[[plant", 1), r"bad.toml: not valid TOML|plant must be a table"),
    ],
)
def test_bad_plant_files(tmp_path: Path, edit: object, message: str) -> None:
    text = edit(GOOD)  # type: ignore[operator]
    assert text != GOOD
    with pytest.raises(ConfigError, match=message) as err:
        load_plant_file(_write(tmp_path, text))
    assert "\n" not in str(err.value)
    assert err.value.exit_code == 2


def test_missing_and_not_toml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such plant file"):
        load_plant_file(tmp_path / "none.toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_plant_file(_write(tmp_path, "a = = 1"))
    with pytest.raises(ConfigError, match=r"the \[plant\] table is missing"):
        load_plant_file(_write(tmp_path, 'schema = "exo-plant/1"\n'))
