"""The host dies mid-trial (kill -9): the CiA 402 drive disables itself within its heartbeat
consumer time (1016h, written by the host at the trial's start; design/drives.md). The host is
``exo run-trial`` in another process, the emulated drive in this one, on the exo_unix bus the rig
tests use across processes; nothing of the host runs after the kill, so only the drive's own
consumer can stop the motor."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import pytest
from drive_harness import NODE_ID, cia402_rig_extra
from rig_harness import FAULT_TIMING, RELAXED_LIMITS, RELAXED_SAFETY, write_protocol

from exo_cli.protocol import load_protocol
from exo_cli.rig.drives import emcy as cia

pytestmark = pytest.mark.slow
CONSUMER_S = 0.050  #: the consumer time under test (a stall of this loaded VM trips 20 ms before the kill)
TICK_S = 0.001  #: the emulated drive checks its consumer every physics tick
MARGIN_S = 0.0025  #: rig_harness.MARGIN_S


def test_the_drive_disables_itself_when_the_host_is_killed(tmp_path: Path, stall_probe: Any) -> None:
    import can

    from exo_cli.rig.emulators.cia402 import Cia402Emulator

    timing = {**FAULT_TIMING, "cycles": 3}
    proto_path = write_protocol(tmp_path / "p.toml", timing=timing, safety=RELAXED_SAFETY)
    proto = load_protocol(proto_path)
    notes = []
    for attempt in range(1, 4):
        channel = f"hd-{uuid.uuid4().hex[:8]}"
        emu = Cia402Emulator(
            can.Bus(interface="exo_unix", channel=channel), proto, proto.subject("S1"), node_id=NODE_ID, own_bus=True
        )
        emu.start()
        rig = tmp_path / f"rig{attempt}.toml"
        lim = "".join(f"{k} = {v!r}\n" for k, v in {**RELAXED_LIMITS, "startup_timeout_s": 5.0}.items())
        rig.write_text(
            f'[can]\ninterface = "exo_unix"\nchannel = "{channel}"\n\n[imu]\nport = "{emu.imu_port}"\n\n'
            f"[limits]\n{lim}\n" + cia402_rig_extra(heartbeat_timeout_s=CONSUMER_S),
            encoding="utf-8",
        )
        cmd = [sys.executable, "-c", "from exo_cli.cli.main import main; main()", "run-trial", str(proto_path)]
        cmd += ["--plant", "rig", "--rig", str(rig), "-s", "S1", "-q", "-o", str(tmp_path / f"out{attempt}")]
        host = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + 60
            while not emu.enables and host.poll() is None and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(0.3)  # mid-trial: enabled, the subject bending
            enabled = emu.state == cia.OPERATION_ENABLED and emu.consumer_tripped_s is None
            t_kill = time.perf_counter()
            os.kill(host.pid, signal.SIGKILL)
            host.wait(timeout=10)
            while emu.consumer_tripped_s is None and time.perf_counter() < t_kill + 2.0:
                time.sleep(0.001)
            last_hb = emu.last_host_hb_s
            tripped = emu.consumer_tripped_s
            torque = emu._torque()
            state = emu.state
        finally:
            if host.poll() is None:
                host.kill()
            emu.close()
        out = host.stdout.read().decode(errors="replace") if host.stdout else ""
        if not enabled:
            notes.append(f"attempt {attempt}: the trial was not running at the kill ({state}; {out[-300:]})")
            continue
        assert tripped is not None, "the drive never noticed the host had gone"
        since_kill = tripped - t_kill
        since_hb = tripped - last_hb
        stall = stall_probe.frozen_s(last_hb, tripped, less_s=0.0005)
        print(
            f"HOST-DEATH cia402: the drive disabled {since_kill * 1e3:.1f} ms after kill -9, "
            f"{since_hb * 1e3:.1f} ms after the host's last heartbeat (consumer time {CONSUMER_S * 1e3:.0f} ms, "
            f"machine stall inside {stall * 1e3:.1f} ms); EMCY {[hex(c) for c in emu.emcy_sent]}"
        )
        assert state == cia.FAULT and torque == (0, 0.0, 0.0)
        assert 0x8130 in emu.emcy_sent
        assert since_hb - stall <= CONSUMER_S + TICK_S + MARGIN_S
        assert since_kill <= since_hb + 1e-9  # the last heartbeat came before the kill
        return
    pytest.fail("; ".join(notes))
