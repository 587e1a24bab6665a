"""The rig file (design/rig-interface.md, "The rig configuration file"): every mistake is one
sentence naming the file and the key, exit status 2; its [limits] only ever tighten the
protocol's [safety], and reach the supervisor."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.errors import ConfigError
from exo_cli.protocol import load_protocol
from exo_cli.protocol.schema import SafetyConfig
from exo_cli.rig.config import LimitsConfig, load_rig_file, merged_safety
from exo_cli.rig.drive import open_bus

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"
GOOD = '[can]\ninterface = "virtual"\nchannel = "c"\n[imu]\nport = "/dev/null"\n'


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "rig.toml"
    p.write_text(text)
    return p


def test_the_documented_example_loads(tmp_path: Path) -> None:
    rig = load_rig_file(
        write(
            tmp_path,
            (
                '[can]\ninterface = "socketcan"\nchannel = "can0"\nbitrate = 1000000\n'
                '[imu]\nport = "/dev/ttyUSB0"\nbaudrate = 921600\n'
                "[limits]\nmax_force_n = 250.0\ndrive_timeout_s = 0.010\nimu_timeout_s = 0.020\n"
            ),
        )
    )
    c = rig.config
    assert (c.can.interface, c.can.channel, c.can.bitrate) == ("socketcan", "can0", 1_000_000)
    assert (c.imu.port, c.imu.baudrate) == ("/dev/ttyUSB0", 921600)
    assert (c.limits.max_force_n, c.limits.drive_timeout_s, c.limits.imu_timeout_s) == (250.0, 0.010, 0.020)


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ('[imu]\nport = "/dev/null"\n', "can is missing"),
        ('[can]\ninterface = "virtual"\n[imu]\nport = "x"\n', "can.channel is missing"),
        (GOOD + '[limits]\nmax_force_n = "high"\n', "limits.max_force_n must be a number"),
        (GOOD + "[limits]\ndrive_timeout_s = 0\n", "limits.drive_timeout_s must be greater than 0"),
        (GOOD + "[limits]\nimu_timeout_s = 5.0\n", "limits.imu_timeout_s must be at most 0.2"),
        (GOOD + "[limits]\nmax_force_n = 2000\n", "limits.max_force_n must be at most 1500"),
        (GOOD + "[limits]\ndrive_timeout = 0.01\n", "limits.drive_timeout is not a known key"),
        (GOOD.replace("1000000", "") + "[can2]\n", "can2 is not a known key"),
        ("[can\n", "not valid TOML"),
    ],
)
def test_bad_rig_files(tmp_path: Path, text: str, words: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_rig_file(path)
    msg = str(err.value)
    assert msg.startswith(str(path)) and words in msg and "\n" not in msg
    assert err.value.exit_code == 2


def test_unknown_interface_is_a_config_error(tmp_path: Path) -> None:
    rig = load_rig_file(write(tmp_path, GOOD.replace('"virtual"', '"nonesuch"')))
    with pytest.raises(ConfigError, match=re.escape('can.interface "nonesuch" is not a python-can interface')):
        open_bus(rig.config.can, source="rig.toml")


def test_limits_take_the_stricter_of_protocol_and_rig() -> None:
    proto = SafetyConfig(max_force_n=300.0, drive_timeout_s=0.005, imu_timeout_s=0.030)
    rig = LimitsConfig(max_force_n=250.0, drive_timeout_s=0.010, imu_timeout_s=0.020)
    m = merged_safety(proto, rig, source="rig.toml")
    assert (m.max_force_n, m.drive_timeout_s, m.imu_timeout_s) == (250.0, 0.005, 0.020)
    # the rest of the protocol's safety table is kept
    assert m.trunk_angle_max_rad == proto.trunk_angle_max_rad and m.stop_hold_s == proto.stop_hold_s


def test_a_rig_limit_below_the_reference_clamp_is_refused() -> None:
    words = "limits.max_force_n (200 N) is below the protocol's safety.force_ref_limit_n"
    with pytest.raises(ConfigError, match=re.escape(words)):
        merged_safety(SafetyConfig(), LimitsConfig(max_force_n=200.0), source="rig.toml")


def test_the_rig_limits_reach_the_supervisor(tmp_path: Path) -> None:
    """RigPlant.safety_limits is what run_session builds the supervisor and controller from."""
    from exo_cli.plant.base import Plant
    from exo_cli.rig.plant import RigPlant

    rig = load_rig_file(write(tmp_path, GOOD + "[limits]\nmax_force_n = 260.0\ndrive_timeout_s = 0.008\n"))
    proto = load_protocol(PROTOCOL)
    plant = RigPlant(rig, proto.body.safety, proto.body.timing)
    s = plant.safety_limits(proto.body.safety)
    assert (s.max_force_n, s.drive_timeout_s, s.imu_timeout_s) == (260.0, 0.008, 0.020)
    assert Plant.safety_limits(plant, proto.body.safety) is proto.body.safety  # the base: unchanged
    assert plant.describe()["safety_applied"]["max_force_n"] == 260.0


def test_cli_bad_rig_file_exits_2(tmp_path: Path) -> None:
    path = write(tmp_path, GOOD + "[limits]\nimu_timeout_s = -1\n")
    res = CliRunner().invoke(
        app,
        ["run-trial", str(PROTOCOL), "-s", "S1", "--plant", "rig", "--rig", str(path), "-q", "-o", str(tmp_path / "o")],
    )
    assert res.exit_code == 2
    assert "limits.imu_timeout_s must be greater than 0" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "o").exists()
