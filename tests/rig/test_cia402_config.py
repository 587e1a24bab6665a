"""``[drive] protocol`` and its tables in the rig file (design/drives.md): every mistake is one
sentence naming the file and the key, exit status 2, through the CLI too."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.errors import ConfigError
from exo_cli.rig.config import load_rig_file
from exo_cli.rig.drives.config import parse_object

GOOD = '[can]\ninterface = "virtual"\nchannel = "c"\n[imu]\nport = "/dev/null"\n'
CIA = GOOD + '[drive]\nprotocol = "cia402"\n[drive.cia402]\nnode_id = 1\neds = "drive.eds"\n'


def write(tmp_path: Path, text: str, eds: bool = True) -> Path:
    if eds:
        (tmp_path / "drive.eds").write_text("[FileInfo]\n")
    p = tmp_path / "rig.toml"
    p.write_text(text)
    return p


def test_default_protocol_is_the_papers_board(tmp_path: Path) -> None:
    assert load_rig_file(write(tmp_path, GOOD)).config.drive.protocol == "exo-rig-v1"


def test_the_documented_cia402_table_loads(tmp_path: Path) -> None:
    text = CIA + (
        'mode = "csv"\nvelocity_per_rad_s = 9.5493\nposition_per_rad = 651.9\ncurrent_object = "0x30D1:2"\n'
        "current_per_a = 1000.0\nheartbeat_s = 0.010\nheartbeat_timeout_s = 0.020\nhost_node_id = 127\n"
        '[load_cell]\nsource = "cia402"\nobject = "0x3160:1"\nnewton_per_unit = 0.05\nzero = 120\n'
    )
    c = load_rig_file(write(tmp_path, text)).config.drive.cia402
    assert c is not None and (c.node_id, c.mode_code, c.consumer_timeout_s) == (1, 9, 0.020)
    assert parse_object(c.current_object, "x") == (0x30D1, 2)


@pytest.mark.parametrize(
    ("text", "eds", "words"),
    [
        (CIA.replace("node_id = 1", "node_id = 128"), True, "drive.cia402.node_id must be at most 127"),
        (CIA.replace("node_id = 1", "node_id = 0"), True, "drive.cia402.node_id must be at least 1"),
        (CIA, False, "drive.cia402.eds: the EDS file"),
        (CIA + "colour = 3\n", True, "drive.cia402.colour is not a known key"),
        (CIA.replace('"cia402"\n[', '"canopen"\n['), True, "drive.protocol must be one of"),
        (GOOD + '[drive]\nprotocol = "cia402"\n', True, "drive.cia402 is missing"),
        (CIA + 'mode = "csp"\n', True, "drive.cia402.mode must be one of"),
        (CIA + 'current_object = "6078"\n', True, "drive.cia402.current_object must be an object"),
        (CIA + "heartbeat_s = 0.0105\n", True, "whole milliseconds"),
        (CIA + "host_node_id = 1\n", True, "host_node_id must differ"),
        (GOOD + "[drive.odrive]\nnode_id = 64\n", True, "drive.odrive.node_id must be at most 63"),
        (GOOD + "[drive.odrive]\nnode_id = 3\n", True, 'drive.protocol is "exo-rig-v1"'),
        (GOOD + '[load_cell]\nsource = "cia402"\nobject = "0x3160:1"\n', True, 'needs drive.protocol = "cia402"'),
        (CIA + '[load_cell]\nsource = "cia402"\n', True, "load_cell.object: needed"),
        (GOOD + '[load_cell]\nsource = "can"\ndbc = "a.dbc"\nmessage = "M"\nsignal = "s"\n', True, "a.dbc does not"),
        (CIA, True, 'on a CiA 402 rig it is "cia402"'),
        (GOOD + '[drive]\nprotocol = "odrive-cansimple"\n', True, "an ODrive reports no load cell"),
        (
            GOOD + '[load_cell]\nsource = "can"\ndbc = "{amp}"\nmessage = "LoadCell"\nsignal = "Force"\n',
            True,
            "for the other",
        ),
        (
            GOOD + '[drive]\nprotocol = "odrive-cansimple"\n[load_cell]\nsource = "can"\ndbc = "{amp}"\n'
            'message = "LoadCell"\nsignal = "Torque"\n',
            True,
            '"Torque" is not a signal of LoadCell',
        ),
    ],
)
def test_mistakes_are_one_sentence_naming_the_key(tmp_path: Path, text: str, eds: bool, words: str) -> None:
    from exo_cli.rig.emulators import odrive as emulated

    path = write(tmp_path, text.replace("{amp}", str(emulated.amplifier_dbc())), eds)
    with pytest.raises(ConfigError) as err:
        load_rig_file(path)
    msg = str(err.value)
    assert msg.startswith(str(path)) and words in msg and msg.count("\n") == 0, msg


def test_a_can_load_cell_loads(tmp_path: Path) -> None:
    from exo_cli.rig.emulators import odrive as emulated

    text = GOOD + '[drive]\nprotocol = "odrive-cansimple"\n[drive.odrive]\nnode_id = 3\n'
    text += f'[load_cell]\nsource = "can"\ndbc = "{emulated.amplifier_dbc()}"\nmessage = "LoadCell"\nsignal = "Force"\n'
    c = load_rig_file(write(tmp_path, text)).config
    assert c.drive.odrive is not None and c.drive.odrive.node_id == 3 and c.load_cell.source == "can"


def test_cli_exit_status_2(tmp_path: Path) -> None:
    path = write(tmp_path, CIA.replace("node_id = 1", "node_id = 200"))
    proto = Path(__file__).resolve().parents[2] / "protocols" / "stoop-8s.toml"
    res = CliRunner().invoke(app, ["emulate-rig", "--rig", str(path), "-p", str(proto), "-s", "S1"])
    assert res.exit_code == 2 and "node_id must be at most 127" in res.output, res.output
    assert "Traceback" not in res.output
