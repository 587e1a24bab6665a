"""ODrive CAN Simple (design/drives.md): the DBC's frames against the documented byte layout, axis
errors decoded, and a short closed-loop trial on the emulated ODrive (virtual bus) that
completes, tracks, and carries the ODrive's serial and firmware in its file."""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

import pytest
from drive_harness import ODRIVE_SET_AXIS_STATE, emulated_drive
from rig_harness import E2E_TIMING, RELAXED_LIMITS, RELAXED_TRIAL_SAFETY, run_on_emulated_rig, write_protocol

from exo_cli.protocol import load_protocol
from exo_cli.rig.dbc import codec_for
from exo_cli.rig.drives import odrive
from exo_cli.trial.reader import load_trial


def test_the_dbc_encodes_the_documented_layout() -> None:
    msgs = odrive.load_messages()
    vel = codec_for(msgs["Set_Input_Vel"])
    # node 1, Set_Input_Vel 0x0D: identifier 1 << 5 | 0x0D = 0x02D; two little-endian float32
    assert 1 << 5 | msgs["Set_Input_Vel"].frame_id == 0x02D
    assert vel.encode(-2.5, 0.25) == struct.pack("<ff", -2.5, 0.25) == bytes.fromhex("000020c00000803e")
    hb = codec_for(msgs["Heartbeat"])
    err, state, result, done = hb.decode(bytes.fromhex("0100008008000100"))
    assert (err, state, result, done) == (0x80000001, 8, 0, 1)
    assert codec_for(msgs["Set_Axis_State"]).encode(8) == struct.pack("<I", 8)
    est = codec_for(msgs["Get_Encoder_Estimates"]).decode(struct.pack("<ff", 1.5, -0.25))
    assert est == (1.5, -0.25)


def _per_axis_dbc(path: Path, axes: int) -> Path:
    """The shipped DBC rewritten as DBC files for several axes name it: ``AxisN_<message>``, with
    node N's identifiers (N << 5 | command)."""
    import re

    text = odrive.dbc_path().read_text()
    head, body = text.split("BO_ ", 1)
    blocks = ["BO_ " + b for b in ("BO_ " + body).split("BO_ ")[1:]]
    out = [head]
    for n in range(axes):
        for b in blocks:
            out.append(
                re.sub(r"^BO_ (\d+) (\w+):", lambda m, n=n: f"BO_ {n << 5 | int(m.group(1))} Axis{n}_{m.group(2)}:", b)
            )
    path.write_text("".join(out))
    return path


def test_a_dbc_that_names_each_axis_gives_the_same_frames(tmp_path: Path) -> None:
    shipped = odrive.load_messages()
    per_axis = odrive.load_messages(_per_axis_dbc(tmp_path / "axes.dbc", 2))
    assert per_axis.keys() == shipped.keys()
    for name, m in shipped.items():
        other = per_axis[name]
        assert other.name == f"Axis0_{name}" and other.frame_id & odrive.COMMAND_MASK == m.frame_id
        assert [(s.name, s.start, s.length) for s in other.signals] == [(s.name, s.start, s.length) for s in m.signals]
    assert codec_for(per_axis["Set_Input_Vel"]).encode(-2.5, 0.25) == codec_for(shipped["Set_Input_Vel"]).encode(
        -2.5, 0.25
    )


def test_axis_errors_are_decoded() -> None:
    assert odrive.describe_axis_error(0x01001000) == (
        "ODrive axis error 0x01001000 (CURRENT_LIMIT_VIOLATION, WATCHDOG_TIMER_EXPIRED)"
    )
    assert "unknown bits 0x00000080" in odrive.describe_axis_error(0x80)


@pytest.mark.slow
@pytest.mark.shared_cores  # the frames, the axis states, the file: no deadline or timeout checked
def test_a_trial_on_the_emulated_odrive(tmp_path: Path) -> None:
    proto_path = write_protocol(tmp_path / "short.toml", timing=E2E_TIMING, safety=RELAXED_TRIAL_SAFETY)
    proto = load_protocol(proto_path)
    outcomes: list[Any] = []
    for attempt in range(3):
        d = tmp_path / f"a{attempt}"
        d.mkdir()
        with emulated_drive(d, proto, proto.subject("S1"), "odrive-cansimple", limits=RELAXED_LIMITS) as rig:
            result, plant = run_on_emulated_rig(rig, proto_path, "S1", d / "out")
            emu = rig.emulator
            frames = list(rig.listener.frames)
        outcomes.append(result.outcomes[0])
        if outcomes[-1].status == "complete":
            break
    o = outcomes[-1]
    assert o.status == "complete", [x.reason for x in outcomes]
    trial = load_trial(o.path)
    assert trial.attrs["drive_protocol"] == "odrive-cansimple"
    ident = json.loads(str(trial.attrs["drive_identity"]))
    assert ident["serial"] == "3A5E00000001" and ident["firmware"] == "0.6.11"
    # closed loop only twice (start-up check, trial), idle at the end; Set_Input_Vel every tick
    states = [f.word for f in frames if f.word >= 0]
    assert states.count(odrive.CLOSED_LOOP) == 2 and states[-1] == odrive.IDLE
    assert sum(1 for f in frames if f.word == -1) >= trial.n_samples
    assert emu.axis_state == odrive.IDLE and emu.axis_error == 0
    s = trial.signals
    inside = s["cycle"] >= 0
    rmse = float(((s["force"][inside] - s["force_ref"][inside]) ** 2).mean() ** 0.5)
    assert 0.0 < rmse < 0.2 * float(s["force_ref"][inside].max())
    assert plant.stats()["can"]["load_cell_frames"] > trial.n_samples / 2
    assert ODRIVE_SET_AXIS_STATE
