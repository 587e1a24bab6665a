"""CiA 402 over CANopen (design/drives.md): EMCY and statusword decoding, the emulated drive's
state machine, and a short closed-loop trial on the emulated drive (virtual bus, pseudo-terminal)
that completes, tracks, and carries the protocol and the drive's 1018h identity in its file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from drive_harness import emulated_drive
from rig_harness import E2E_TIMING, RELAXED_LIMITS, RELAXED_TRIAL_SAFETY, run_on_emulated_rig, write_protocol

from exo_cli.protocol import load_protocol
from exo_cli.rig.drives import emcy as cia
from exo_cli.trial.reader import load_trial


def test_emcy_is_decoded_per_cia301() -> None:
    code, reg, extra = cia.decode_emcy(bytes([0x10, 0x23, 0x03, 0, 0, 0, 0, 0]))
    assert (code, reg) == (0x2310, 0x03)
    text = cia.describe_emcy(code, reg, extra)
    assert text.startswith("EMCY 0x2310 (Current: continuous over-current (motor side))")
    assert "error register 0x03 (generic, current)" in text
    assert "Monitoring: life guard or heartbeat error" in cia.describe_emcy(0x8130, 0x11)
    vendor = cia.describe_emcy(0xFF01, 0x80)
    assert "unknown" not in vendor and "manufacturer specific" in vendor
    with pytest.raises(ValueError):
        cia.decode_emcy(b"\x01")


@pytest.mark.parametrize(
    ("statusword", "state"),
    [
        (0x0250, cia.SWITCH_ON_DISABLED),
        (0x0231, cia.READY),
        (0x0233, cia.SWITCHED_ON),
        (0x0237, cia.OPERATION_ENABLED),
        (0x0217, cia.QUICK_STOP_ACTIVE),
        (0x0218, cia.FAULT),
        (0x021F, cia.FAULT_REACTION),
    ],
)
def test_statusword_states(statusword: int, state: str) -> None:
    assert cia.state_of(statusword) == state


def test_the_emulated_state_machine(tmp_path: Path) -> None:
    import can

    from exo_cli.rig.emulators.cia402 import Cia402Emulator

    proto = load_protocol(Path(__file__).resolve().parents[2] / "protocols" / "stoop-8s.toml")
    emu = Cia402Emulator(can.Bus(interface="virtual", channel=f"sm-{tmp_path.name}"), proto, proto.subject("S1"))
    try:
        seq = [(cia.CW_ENABLE, cia.SWITCH_ON_DISABLED)]  # no jump from switch on disabled to enabled
        seq += [(cia.CW_SHUTDOWN, cia.READY), (cia.CW_SWITCH_ON, cia.SWITCHED_ON)]
        seq += [(cia.CW_ENABLE, cia.OPERATION_ENABLED)]
        seq += [(cia.CW_QUICK_STOP, cia.QUICK_STOP_ACTIVE), (cia.CW_DISABLE_VOLTAGE, cia.SWITCH_ON_DISABLED)]
        for cw, state in seq:
            emu._controlword(cw, 0.0)
            assert emu.state == state, (hex(cw), emu.state)
        emu._enter_fault(0x2310, 3, emcy=False)
        for cw in (cia.CW_SHUTDOWN, cia.CW_ENABLE, cia.CW_DISABLE_VOLTAGE):
            emu._controlword(cw, 0.0)
            assert emu.state == cia.FAULT  # nothing but a fault reset leaves the fault
        emu._controlword(cia.CW_FAULT_RESET, 0.0)
        assert emu.state == cia.SWITCH_ON_DISABLED and emu.error_code == 0
        emu._enter_fault(0x2310, 3, emcy=False)
        emu._controlword(cia.CW_FAULT_RESET, 0.0)  # bit 7 still set: no rising edge, no reset
        assert emu.state == cia.FAULT
    finally:
        emu.close()


@pytest.mark.slow
@pytest.mark.shared_cores  # the frames, the state machine, the file: no deadline or timeout checked
def test_a_trial_on_the_emulated_cia402_drive(tmp_path: Path) -> None:
    proto_path = write_protocol(tmp_path / "short.toml", timing=E2E_TIMING, safety=RELAXED_TRIAL_SAFETY)
    proto = load_protocol(proto_path)
    subj = proto.subject("S1")
    outcomes: list[Any] = []
    for attempt in range(3):  # a machine stall longer than the relaxed timeouts stops it: again
        d = tmp_path / f"a{attempt}"
        d.mkdir()
        with emulated_drive(d, proto, subj, "cia402", limits=RELAXED_LIMITS) as rig:
            result, plant = run_on_emulated_rig(rig, proto_path, "S1", d / "out")
            emu = rig.emulator
            frames = list(rig.listener.frames)
        outcomes.append(result.outcomes[0])
        if outcomes[-1].status == "complete":
            break
    o = outcomes[-1]
    assert o.status == "complete", [x.reason for x in outcomes]
    trial = load_trial(o.path)
    assert trial.attrs["drive_protocol"] == "cia402"
    ident = json.loads(str(trial.attrs["drive_identity"]))
    assert (ident["vendor_id"], ident["product_code"], ident["revision"]) == (0, 0x00402001, 0x00010000)
    assert trial.config["plant"]["drive"]["eds_sha256"]
    # every tick sent RPDO + SYNC and the drive answered every SYNC with its 3 TPDOs
    assert emu.syncs >= trial.n_samples and emu.tpdo_frames >= 3 * trial.n_samples
    # the state machine: enable (0x000F) only after the start-up's walk; the end: quick stop, then
    # disable voltage, held for at least 100 ms
    words = [f.word for f in frames]
    first_enable = words.index(cia.CW_ENABLE)
    assert words[:first_enable].count(cia.CW_SHUTDOWN) > 0 and cia.CW_SWITCH_ON in words[:first_enable]
    last_enable = len(words) - 1 - words[::-1].index(cia.CW_ENABLE)
    tail = frames[last_enable + 1 :]
    assert tail[0].word == cia.CW_QUICK_STOP and tail[-1].word == cia.CW_DISABLE_VOLTAGE
    assert tail[-1].t - tail[0].t >= 0.099
    assert emu.state == cia.SWITCH_ON_DISABLED and emu.consumer_tripped_s is None
    assert emu._consumer == (0, 0.0)  # the host switched the drive's consumer off as it left
    s = trial.signals
    inside = s["cycle"] >= 0
    rmse = float(((s["force"][inside] - s["force_ref"][inside]) ** 2).mean() ** 0.5)
    assert 0.0 < rmse < 0.2 * float(s["force_ref"][inside].max())
    assert plant.stats()["can"]["faults"] == []


def test_a_drive_in_fault_is_reset_only_when_the_operator_says_so(tmp_path: Path) -> None:
    """Start-up refuses a drive in fault (one sentence naming the EMCY code it reads from 603Fh);
    with the operator's --reset-drive-fault it resets it (6040h bit 7 rising, by SDO) and starts."""
    from exo_cli.errors import ExoError
    from exo_cli.rig.session import open_rig_plant

    proto_path = write_protocol(tmp_path / "p.toml", timing=E2E_TIMING, safety=RELAXED_TRIAL_SAFETY)
    proto = load_protocol(proto_path)
    subj = proto.subject("S1")
    with emulated_drive(tmp_path, proto, subj, "cia402", limits=RELAXED_LIMITS) as rig:
        rig.emulator.inject("emcy", code=0x4310, register=0x09)
        with pytest.raises(ExoError) as err:
            open_rig_plant(rig.rig_path, proto, subj)
        msg = str(err.value)
        assert "is in fault" in msg and "0x4310" in msg and "--reset-drive-fault" in msg, msg
        assert rig.emulator.state == cia.FAULT  # nothing reset it
        plant = open_rig_plant(rig.rig_path, proto, subj, reset_drive_fault=True)
        try:
            assert rig.emulator.state == cia.SWITCHED_ON and rig.emulator.error_code == 0
            assert plant.link is not None and plant.link.fault_detail() == ""
        finally:
            plant.close()
