"""The ``exo_unix`` python-can interface (exo_cli/rig/unixcan.py): frames cross between the two
ends of a channel intact, a bus never receives its own, a third end is refused, filters skip
frames without ending a drain; and a trial on the emulator over it stops safely when the drive
goes silent (mode 0 at once and for at least 100 ms, the trial file aborted with the reason)."""

from __future__ import annotations

import socket
import time
import uuid
from pathlib import Path
from typing import Any

import can
import pytest
from rig_harness import FAULT_TIMING, RELAXED_SAFETY, RELAXED_WATCHDOG_S, write_protocol

from exo_cli.protocol import load_protocol
from exo_cli.rig.drive import DriveLink, natively_filtered
from exo_cli.rig.unixcan import FRAME, UnixCanBus, address
from exo_cli.trial.reader import load_trial


def channel() -> str:
    return f"t-{uuid.uuid4().hex[:8]}"


def recv_within(bus: Any, timeout_s: float = 2.0) -> can.Message | None:
    """The next frame, waiting at most ``timeout_s`` (the other end's datagram may still be on
    its way on a busy machine)."""
    return bus.recv(timeout_s)


def test_interface_is_found_by_python_can() -> None:
    assert "exo_unix" in can.interfaces.VALID_INTERFACES
    ch = channel()
    a = can.Bus(interface="exo_unix", channel=ch)
    b = can.Bus(interface="exo_unix", channel=ch, bitrate=1_000_000)  # the rig file's keys
    try:
        assert isinstance(a, UnixCanBus) and (a.end, b.end) == (0, 1)
    finally:
        a.shutdown()
        b.shutdown()


def test_frames_cross_intact_and_never_come_back_to_the_sender() -> None:
    ch = channel()
    a, b = UnixCanBus(ch), UnixCanBus(ch)
    try:
        sent = [
            can.Message(arbitration_id=0x200, data=bytes([1, 2, 3, 4, 5, 6, 7, 8]), is_extended_id=False),
            can.Message(arbitration_id=0x1ABCDE12, data=b"\xff", is_extended_id=True),
            can.Message(arbitration_id=0x281, is_remote_frame=True, dlc=8, is_extended_id=False),
            can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False),
        ]
        before = time.time()
        for m in sent:
            a.send(m)
        for m in sent:
            got = recv_within(b)
            assert got is not None
            assert got.arbitration_id == m.arbitration_id
            assert got.is_extended_id == m.is_extended_id
            assert got.is_remote_frame == m.is_remote_frame
            assert got.dlc == m.dlc
            assert bytes(got.data) == bytes(m.data)  # a remote frame carries none
            assert before <= got.timestamp <= time.time()  # the sender's time.time() at send
        assert b.recv(0.0) is None
        assert a.recv(0.0) is None  # no echo of its own frames
        b.send(sent[0])
        got = recv_within(a)
        assert got is not None and bytes(got.data) == bytes(sent[0].data)  # both directions
    finally:
        a.shutdown()
        b.shutdown()


def test_a_third_end_is_refused_and_a_closed_end_can_be_reopened() -> None:
    ch = channel()
    a, b = UnixCanBus(ch), UnixCanBus(ch)
    try:
        with pytest.raises(can.CanInitializationError, match="both ends"):
            UnixCanBus(ch)
        b.shutdown()
        c = UnixCanBus(ch)  # the emulator restarted: it takes the free end
        try:
            assert c.end == 1
            a.send(can.Message(arbitration_id=0x200, data=bytes(8), is_extended_id=False))
            assert recv_within(c) is not None
        finally:
            c.shutdown()
    finally:
        a.shutdown()


def test_sending_with_nobody_at_the_other_end_drops_the_frame() -> None:
    a = UnixCanBus(channel())
    try:
        a.send(can.Message(arbitration_id=0x200, data=bytes(8), is_extended_id=False))  # no error
        assert a.recv(0.0) is None
    finally:
        a.shutdown()


def test_a_filtered_frame_does_not_end_a_drain() -> None:
    """python-can's software filter makes recv(0) return None at the first frame it rejects;
    here the rejected frame is skipped and the wanted one behind it returned."""
    ch = channel()
    a = UnixCanBus(ch)
    b = UnixCanBus(ch, can_filters=[{"can_id": 0x281, "can_mask": 0x7FF, "extended": False}])
    try:
        assert natively_filtered(b)
        a.send(can.Message(arbitration_id=0x200, data=bytes(8), is_extended_id=False))
        a.send(can.Message(arbitration_id=0x281, data=bytes(8), is_extended_id=False))
        got = recv_within(b)
        assert got is not None and got.arbitration_id == 0x281
        assert b.recv(0.0) is None
    finally:
        a.shutdown()
        b.shutdown()


def test_a_malformed_datagram_is_an_error_not_a_frame() -> None:
    ch = channel()
    b = UnixCanBus(ch)
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        s.sendto(b"\x00" * (FRAME.size - 3), address(ch, b.end))
        with pytest.raises(can.CanOperationError, match="bytes"):
            recv_within(b)
        # and a DriveLink counts it as a bad frame and goes on (it is never fatal)
        link = DriveLink(b)
        s.sendto(b"\x00" * 5, address(ch, b.end))
        deadline = time.monotonic() + 2.0
        while link.received["bad"] == 0 and time.monotonic() < deadline:
            link.poll()
            time.sleep(0.001)
        assert link.received["bad"] == 1
    finally:
        s.close()
        b.shutdown()


def test_a_silent_drive_over_exo_unix_stops_the_trial_safely(tmp_path: Path) -> None:
    """The whole host path over exo_unix: the emulator in this process on one end, the rig on
    the other; the drive goes silent 0.05 s after the enable, the host's drive timeout stops the
    trial (aborted, with the reason), and the emulator keeps receiving mode 0 from the stop on
    for at least 100 ms (rig-interface.md). What counts is what the emulator received, recorded
    at its end of the link, not when."""
    from exo_cli.rig.emulator import RigEmulator
    from exo_cli.rig.session import open_rig_plant
    from exo_cli.run.session import SessionOptions, run_session

    ch = channel()
    proto_path = write_protocol(tmp_path / "protocol.toml", timing=FAULT_TIMING, safety=RELAXED_SAFETY)
    proto = load_protocol(proto_path)
    subj = proto.subject("S1")
    bus = UnixCanBus(ch)
    received: list[tuple[float, int, int]] = []  # (perf_counter, mode, counter) of every command
    recv = bus.recv

    def recording(timeout: float | None = None) -> can.Message | None:
        msg = recv(timeout)
        if msg is not None and msg.arbitration_id == 0x200 and len(msg.data) == 8:
            received.append((time.perf_counter(), msg.data[6], msg.data[7]))
        return msg

    bus.recv = recording  # type: ignore[method-assign]
    emu = RigEmulator(bus, proto, subj, own_bus=True, watchdog_s=RELAXED_WATCHDOG_S)
    emu.start()
    rig = tmp_path / "rig.toml"
    rig.write_text(
        f'[can]\ninterface = "exo_unix"\nchannel = "{ch}"\n\n[imu]\nport = "{emu.imu_port}"\n\n'
        "[limits]\ndrive_timeout_s = 0.1\nimu_timeout_s = 0.2\n",
        encoding="utf-8",
    )
    try:
        emu.inject_after_enable("drive_silent", 0.05)
        plant = open_rig_plant(rig, proto, subj)
        try:
            result = run_session(proto, [subj], SessionOptions(out=tmp_path / "out", force=True), plant=plant)
        finally:
            plant.close()
    finally:
        emu.close()
    o = result.outcomes[0]
    assert o.status == "aborted"
    assert "no DriveStatus for" in o.reason
    trial = load_trial(o.path)
    assert trial.status == "aborted" and "no DriveStatus for" in str(trial.attrs["abort_reason"])
    t_inj = emu.stats.injected["drive_silent"]
    enabled = [r for r in received if r[1] in (1, 2)]
    assert enabled, "the drive was never enabled"
    after = [r for r in received if r[0] > t_inj]
    first_zero = next(i for i, r in enumerate(after) if r[1] == 0)
    zeros = after[first_zero:]
    assert all(r[1] == 0 for r in zeros), "a command other than mode 0 after the stop"
    # at least 100 ms of mode 0 from the stop on, by the host's own send times (its counters)
    assert plant._stop_s is not None
    last_sent = plant.link.send_times[zeros[-1][2]]
    assert last_sent - plant._stop_s >= 0.100
    assert len(zeros) >= 50  # fed at about 1 kHz by the loop, then the keep-alive
