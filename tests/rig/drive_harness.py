"""Shared pieces of the drive-protocol tests (design/drives.md): an emulated CiA 402 or ODrive rig
on python-can's ``virtual`` bus and a pseudo-terminal, a rig file naming it, and a listener that
timestamps every command frame the host sends (the RPDO's controlword, the ODrive's
Set_Input_Vel and Set_Axis_State), unpacked by hand from the bytes, independent of the code under
test."""

from __future__ import annotations

import struct
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from rig_harness import write_rig_file

NODE_ID = 1
RPDO1 = 0x200 + NODE_ID  #: CiA 301: RPDO1 of node 1 (controlword, target velocity)
ODRIVE_NODE = 3
ODRIVE_SET_INPUT_VEL = ODRIVE_NODE << 5 | 0x0D
ODRIVE_SET_AXIS_STATE = ODRIVE_NODE << 5 | 0x07
TPDO_IDS = {0x180 + NODE_ID, 0x280 + NODE_ID, 0x380 + NODE_ID}
HEARTBEAT_ID = 0x700 + NODE_ID
ODRIVE_HEARTBEAT = ODRIVE_NODE << 5 | 0x01
ODRIVE_CYCLIC = {ODRIVE_NODE << 5 | 0x09, ODRIVE_NODE << 5 | 0x14}
AMPLIFIER_ID = 0x300  #: the emulators' load-cell amplifier (load_cell_amplifier.dbc)
DRIVE_IDS = TPDO_IDS | {HEARTBEAT_ID, ODRIVE_HEARTBEAT, AMPLIFIER_ID} | ODRIVE_CYCLIC


def cia402_rig_extra(heartbeat_timeout_s: float = 0.2, heartbeat_s: float = 0.01) -> str:
    """The [drive] and [load_cell] tables of the emulated CiA 402 drive (its EDS and units)."""
    from exo_cli.rig.emulators.cia402 import NEWTON_PER_UNIT, POSITION_PER_RAD, RATED_CURRENT_A, eds_path

    return (
        f'[drive]\nprotocol = "cia402"\n\n[drive.cia402]\nnode_id = {NODE_ID}\neds = "{eds_path()}"\n'
        f"current_per_a = {1000.0 / RATED_CURRENT_A!r}\nposition_per_rad = {POSITION_PER_RAD!r}\n"
        f"heartbeat_s = {heartbeat_s!r}\nheartbeat_timeout_s = {heartbeat_timeout_s!r}\n\n"
        f'[load_cell]\nsource = "cia402"\nobject = "0x2100:1"\nnewton_per_unit = {NEWTON_PER_UNIT!r}\n'
    )


def odrive_rig_extra(heartbeat_timeout_s: float = 0.2) -> str:
    """The [drive] and [load_cell] tables of the emulated ODrive and its load-cell amplifier."""
    from exo_cli.rig.emulators.odrive import amplifier_dbc

    return (
        f'[drive]\nprotocol = "odrive-cansimple"\n\n[drive.odrive]\nnode_id = {ODRIVE_NODE}\n'
        f"heartbeat_timeout_s = {heartbeat_timeout_s!r}\n\n"
        f'[load_cell]\nsource = "can"\ndbc = "{amplifier_dbc()}"\nmessage = "LoadCell"\nsignal = "Force"\n'
    )


class Command(NamedTuple):
    t: float  #: arrival at the listener (perf_counter)
    word: int  #: CiA 402 controlword; ODrive: -1 for Set_Input_Vel, else the requested axis state
    value: float  #: CiA 402 target (drive units); ODrive input velocity (turn/s)


class CommandListener:
    """Every command frame on the channel with its arrival time."""

    def __init__(self, channel: str) -> None:
        import can

        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frames: list[Command] = []
        #: (arrival, identifier) of every frame from the drive: TPDOs, heartbeats, EMCY (CiA 402);
        #: the ODrive's cyclic messages
        self.drive_frames: list[tuple[float, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="test-cmd-listener", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        perf = time.perf_counter
        while True:
            msg = self.bus.recv(0.01)
            if msg is None:
                if self._stop.is_set():
                    break
                continue
            t = perf()
            aid, data = msg.arbitration_id, bytes(msg.data)
            if aid == RPDO1 and len(data) >= 6:
                cw, target = struct.unpack_from("<Hi", data)
                self.frames.append(Command(t, cw, float(target)))
            elif aid == ODRIVE_SET_INPUT_VEL and len(data) >= 4:
                self.frames.append(Command(t, -1, struct.unpack_from("<f", data)[0]))
            elif aid == ODRIVE_SET_AXIS_STATE and len(data) >= 4:
                self.frames.append(Command(t, struct.unpack_from("<I", data)[0], 0.0))
            elif aid in DRIVE_IDS:
                self.drive_frames.append((t, aid))

    def last_before(self, ids: set[int], t: float) -> float | None:
        """Arrival of the last drive frame with one of ``ids`` before ``t``."""
        times = [a for a, i in list(self.drive_frames) if i in ids and a < t]
        return max(times) if times else None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.bus.shutdown()


@dataclass
class EmulatedDrive:
    emulator: Any
    listener: CommandListener
    rig_path: Path
    channel: str


@contextmanager
def emulated_drive(
    tmp_path: Path,
    protocol: Any,
    subject: Any,
    drive: str,
    *,
    limits: dict[str, Any] | None = None,
    seed: int = 0,
    rig_extra: str | None = None,
    emulator: dict[str, Any] | None = None,
) -> Iterator[EmulatedDrive]:
    """The emulator of ``drive`` ("cia402" or "odrive-cansimple") on a fresh virtual channel."""
    import can

    channel = f"drv-{uuid.uuid4().hex[:8]}"
    bus = can.Bus(interface="virtual", channel=channel)
    if drive == "cia402":
        from exo_cli.rig.emulators.cia402 import Cia402Emulator

        emu: Any = Cia402Emulator(bus, protocol, subject, node_id=NODE_ID, seed=seed, own_bus=True, **(emulator or {}))
        extra = cia402_rig_extra() if rig_extra is None else rig_extra
    else:
        from exo_cli.rig.emulators.odrive import OdriveEmulator

        # the ODrive's watchdog at 0.2 s: this loaded VM stalls the host for longer than 50 ms
        kw = {"watchdog_timeout_s": 0.2, **(emulator or {})}
        emu = OdriveEmulator(bus, protocol, subject, node_id=ODRIVE_NODE, seed=seed, own_bus=True, **kw)
        extra = odrive_rig_extra() if rig_extra is None else rig_extra
    emu.start()
    listener = CommandListener(channel)
    lim = {"startup_timeout_s": 3.0, **(limits or {})}
    rig = write_rig_file(tmp_path / "rig.toml", channel, emu.imu_port, lim, extra)
    try:
        yield EmulatedDrive(emu, listener, rig, channel)
    finally:
        # the emulator first: the listener stops once the bus has been quiet for 10 ms (everything
        # queued read), and an ODrive emulator's cyclic messages never left such a gap, so each
        # close waited out the listener's 1 s join timeout
        emu.close()
        listener.close()
