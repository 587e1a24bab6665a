"""A CiA 402 drive over CANopen (``protocol = "cia402"``, ``design/drives.md``), through ``canopen``.

Set-up through the library: the EDS or DCF read into an object dictionary
(:class:`canopen.RemoteNode`), NMT commands, SDO reads of 1000h/1018h/6041h and SDO writes of
6060h, 1017h, 1016h and the PDO mapping (:class:`canopen.pdo.PdoMap` ``save``). Then the
state machine, from switch-on-disabled through ready-to-switch-on and switched-on to
operation-enabled with a zero target and back to switched-on (no torque: the plant's mode 0),
the statusword checked at each step. One sentence names the step that failed; the drive is
then never enabled.

Each tick: RPDO1 (6040h controlword, 60FFh target velocity) then SYNC, and the host's own
heartbeat (0x700 + host_node_id) when due; the drive answers the SYNC with its TPDOs
(statusword, velocity, position, current and, with ``[load_cell] source = "cia402"``, the
analogue input), which become the tick's status and sensors with their arrival times, so the
plant's 10 ms drive timeout applies to them as to exo-rig-v1's DriveStatus.

What the library leaves to the caller (design/drives.md) and how it is done here:

* a synchronous RPDO is not sent by setting a mapped variable: the tick packs and sends the
  frame itself, with a ``struct`` layout derived once from the mapping canopen wrote (the
  library's own per-variable path is what ``benchmarks/bench_drive_tick.py`` compares);
* no ``canopen.Network.connect``: its ``can.Notifier`` thread would take the interpreter lock
  between ticks. The link's own receive thread (set-up, stop) and the loop's drain (trial)
  hand SDO replies to :meth:`canopen.Network.notify`;
* the host's heartbeat is not a ``send_periodic`` task (it stops for good at its first failed
  send, and a thread below a SCHED_FIFO loop starves): it goes out with the tick's frames, and
  with the plant's keep-alive before and after the loop.

Safety: a statusword fault bit, an EMCY (decoded per CiA 301 into the stop's reason), a drive
heartbeat missing for the consumer time, or the drive leaving NMT operational is a fault
(rig-interface.md flag bit 1, the supervisor's ``drive fault``); no TPDO for the drive timeout is
the supervisor's drive timeout. A stop sends quick stop (controlword 0x0002, RPDO + SYNC) until
the drive has left operation-enabled, then disable voltage (0x0000); if the drive had stopped
answering, the same two by SDO. The drive's heartbeat consumer (1016h) of the host's heartbeat
stops the motor if the host dies. A fault is never reset here: start-up refuses a drive in
fault unless the operator confirmed the reset (``reset_fault``).
"""

from __future__ import annotations

import hashlib
import math
import struct
import threading
import time
from typing import Any

from exo_cli.errors import ConfigError, ExoError
from exo_cli.plant.base import FLAG_ENABLED, MODE_VELOCITY
from exo_cli.rig.drives import emcy as cia
from exo_cli.rig.drives.config import Cia402Config, parse_object, resolve
from exo_cli.rig.drives.link import CanLoadCell, PolledLink

PROTOCOL = "cia402"
SYNC_ID = 0x080  #: CiA 301 default COB-ID SYNC (1005h)
NMT_OPERATIONAL = 0x05  #: heartbeat state byte
NMT_PRE_OPERATIONAL = 0x7F
QUICK_STOP_MAX_S = 0.050  #: quick stop at most this long before disable voltage
#: CiA 301 data types -> struct codes
_STRUCT = {0x1: "?", 0x2: "b", 0x3: "h", 0x4: "i", 0x5: "B", 0x6: "H", 0x7: "I", 0x8: "f", 0x15: "q", 0x1B: "Q"}
STATUSWORD, VELOCITY, POSITION = (0x6041, 0), (0x606C, 0), (0x6064, 0)
CONTROLWORD, TARGET_VELOCITY = (0x6040, 0), (0x60FF, 0)


class Cia402Link(PolledLink):
    """The host's side of a CiA 402 drive (see the module docstring)."""

    protocol = PROTOCOL

    def __init__(self, bus: Any, rig: Any, *, reset_fault: bool = False) -> None:
        import canopen

        super().__init__(bus, "cia402-rx")
        cfg: Cia402Config = rig.config.drive.cia402
        self.cfg = cfg
        self.source = str(rig.path)
        self.reset_fault = reset_fault
        self.drive_timeout_s = float(rig.config.limits.drive_timeout_s)
        self.eds_path = resolve(cfg.eds, rig.path.parent)
        self.network = canopen.Network(bus)  # no connect(): frames reach it through notify (module docstring)
        try:
            self.node: Any = canopen.RemoteNode(cfg.node_id, str(self.eds_path))
        except Exception as err:
            raise ConfigError(f"{self.source}: drive.cia402.eds: cannot read {self.eds_path} ({err}).") from None
        self.network.add_node(self.node)
        self.node.sdo.RESPONSE_TIMEOUT = cfg.sdo_timeout_s
        od = self.node.object_dictionary
        lc = rig.config.load_cell
        #: the objects the TPDOs carry, in order: statusword, velocity, position, current, load cell
        self.inputs = [STATUSWORD, VELOCITY, POSITION, parse_object(cfg.current_object, "drive.cia402.current_object")]
        self.force_from_drive = lc.source == "cia402"
        if self.force_from_drive:
            self.inputs.append(parse_object(lc.object, "load_cell.object"))
        self._lc_scale, self._lc_zero = float(lc.newton_per_unit), float(lc.zero)
        #: [load_cell] source = "can": a separate amplifier's frame on this bus
        self.can_lc = CanLoadCell(lc, rig.path.parent, self.source) if lc.source == "can" else None
        self._lc_id = self.can_lc.frame_id if self.can_lc is not None else -1
        self._types: dict[tuple[int, int], str] = {}
        for obj in [*self.inputs, CONTROLWORD, TARGET_VELOCITY]:
            var = _od_var(od, obj)
            if var is None:
                raise ConfigError(
                    f"{self.source}: the EDS {self.eds_path} has no object 0x{obj[0]:04X}:{obj[1]} "
                    "(drive.cia402 / load_cell.object)."
                )
            code = _STRUCT.get(var.data_type)
            if code is None:
                raise ConfigError(f"{self.source}: object 0x{obj[0]:04X}:{obj[1]} has a type a PDO cannot carry.")
            self._types[obj] = code
        #: inputs grouped into TPDOs of at most 64 bits each (design/drives.md)
        self.tpdo_groups: list[list[tuple[int, int]]] = []
        bits = 64
        for obj in self.inputs:
            size = 8 * struct.calcsize("<" + self._types[obj])
            if bits + size > 64:
                self.tpdo_groups.append([])
                bits = 0
            self.tpdo_groups[-1].append(obj)
            bits += size
        n_tpdo = sum(1 for k in range(512) if 0x1800 + k in od)
        if len(self.tpdo_groups) > n_tpdo:
            raise ConfigError(
                f"{self.source}: the drive needs {len(self.tpdo_groups)} TPDOs for its inputs, its EDS has {n_tpdo}."
            )
        nid = cfg.node_id
        self.rpdo_id = 0x200 + nid
        self.tpdo_ids = [0x180 + 0x100 * k + nid for k in range(len(self.tpdo_groups))]
        self._tpdo_k = {cob: k for k, cob in enumerate(self.tpdo_ids)}
        self.emcy_id = 0x80 + nid
        self.hb_id = 0x700 + nid
        self.sdo_tx_id = 0x580 + nid
        self.host_hb_id = 0x700 + cfg.host_node_id
        self._rpdo = struct.Struct("<" + self._types[CONTROLWORD] + self._types[TARGET_VELOCITY])
        self._tpdo = [struct.Struct("<" + "".join(self._types[o] for o in g)) for g in self.tpdo_groups]
        # slot of each value in _raw: statusword 0, velocity 1, position 2, current 3, load cell 4
        self._slots = [[self.inputs.index(o) for o in g] for g in self.tpdo_groups]
        self._raw: list[float] = [0.0] * len(self.inputs)
        self._tpdo_at = [0.0] * len(self.tpdo_groups)
        self._full = (1 << len(self.tpdo_groups)) - 1
        self._got = 0
        self._vel_scale = 1.0 / cfg.velocity_per_rad_s
        self._pos_scale = 1.0 / cfg.position_per_rad
        self._cur_scale = 1.0 / cfg.current_per_a
        self._vpr = cfg.velocity_per_rad_s
        self._hb_period = cfg.heartbeat_s
        self._hb_timeout = cfg.consumer_timeout_s
        self._hb_due = 0.0
        self._hb_msg = self._message(arbitration_id=self.host_hb_id, data=b"\x05", is_extended_id=False)
        self._sync_msg = self._message(arbitration_id=SYNC_ID, data=b"", is_extended_id=False)
        #: the controlword mode 0 sends: walks the state machine at start-up, then switched on
        self._cw_idle = cia.CW_DISABLE_VOLTAGE
        self.statusword = 0
        self.drive_hb_s = 0.0
        self.drive_nmt = -1
        self._up = False  #: start-up done: the drive's heartbeat is watched
        self._stop_since: float | None = None
        self._sdo_stop: threading.Thread | None = None
        self.emcy_frames = 0
        self.ident: dict[str, Any] = {}
        self._consumer = 0
        self._armed = False

    # --- faults -------------------------------------------------------------------------------
    def watch(self, now: float) -> int:
        if self._up and now - self.drive_hb_s > self._hb_timeout and "heartbeat" not in self.fault_detail():
            self._latch(
                f"drive heartbeat (1017h) missing for {(now - self.drive_hb_s) * 1e3:.1f} ms "
                f"(consumer time {self._hb_timeout * 1e3:.0f} ms)"
            )
        return self._fault_flag

    # --- host -> drive ------------------------------------------------------------------------
    def send(self, mode: int, velocity_ref_rad_s: float, current_ref_a: float) -> int:
        if mode == MODE_VELOCITY:
            cw = cia.CW_ENABLE
            t = velocity_ref_rad_s * self._vpr
            target = int(t + 0.5) if t >= 0 else -int(0.5 - t)
            if not -0x80000000 <= target <= 0x7FFFFFFF:  # the caller bounds it; never wrap
                target = 0x7FFFFFFF if target > 0 else -0x80000000
        elif mode == 0:
            cw, target = self._cw_idle, 0
        else:  # current control is not a mode this link maps (csv / pv): no torque, counted
            self.send_errors += 1
            self.last_send_error = f"mode {mode} is not supported by the cia402 link (velocity only)"
            cw, target = self._cw_idle, 0
        return self._send_tick(cw, target)

    def _send_tick(self, cw: int, target: int) -> int:
        with self._send_lock:
            counter, now = self._spend_counter()
            self._got = 0
            self._reply_done = False
            ok = self._send(self.rpdo_id, self._rpdo.pack(cw, target))
            bus = self.bus
            try:
                bus.send(self._sync_msg)
                if now >= self._hb_due:
                    self._hb_due = now + self._hb_period
                    bus.send(self._hb_msg)
            except Exception as err:
                self.send_errors += 1
                self.last_send_error = f"{type(err).__name__}: {err}"
                ok = False
            if not ok:
                return -1
            self.sent += 1
            return counter

    def send_stop(self) -> int:
        """Quick stop (0x0002) until the drive has left operation-enabled (at most
        QUICK_STOP_MAX_S), then disable voltage (0x0000); by SDO too if the drive is silent."""
        now = time.perf_counter()
        if self._stop_since is None:
            self._stop_since = now
            st = self.status
            if self._up and (st is None or now - st[0] > self.drive_timeout_s):
                self._sdo_stop = threading.Thread(target=self._stop_by_sdo, name="cia402-sdo-stop", daemon=True)
                self._sdo_stop.start()
        enabled = cia.state_of(self.statusword) == cia.OPERATION_ENABLED
        quick = now - self._stop_since < QUICK_STOP_MAX_S and (enabled or now == self._stop_since)
        self._cw_idle = cia.CW_DISABLE_VOLTAGE
        return self._send_tick(cia.CW_QUICK_STOP if quick else cia.CW_DISABLE_VOLTAGE, 0)

    def _stop_by_sdo(self) -> None:
        for cw in (cia.CW_QUICK_STOP, cia.CW_DISABLE_VOLTAGE):
            try:
                self.node.sdo.download(0x6040, 0, struct.pack("<H", cw))
            except Exception as err:
                self.last_send_error = f"SDO 6040h = 0x{cw:04X}: {err}"

    # --- drive -> host ------------------------------------------------------------------------
    def _handle(self, msg: Any, arrival: float) -> None:
        aid = msg.arbitration_id
        k = self._tpdo_k.get(aid, -1)
        if k >= 0:
            ids = self.tpdo_ids
            raw = self._raw
            for slot, value in zip(self._slots[k], self._tpdo[k].unpack_from(msg.data)):  # noqa: B905
                raw[slot] = value
            self._tpdo_at[k] = arrival
            c = self.counter
            if arrival >= self.send_times[c]:
                self._got |= 1 << k
                if self._got == self._full:
                    self._reply_done = True
            if k == 0:
                sw = int(raw[0])
                self.statusword = sw
                if sw & cia.SW_FAULT and "statusword" not in self.fault_detail():
                    self._latch(f"statusword 0x{sw:04X} ({cia.state_of(sw)})")
                flags = (FLAG_ENABLED if sw & 0x6F == 0x27 else 0) | self._fault_flag
                echo = c if arrival >= self.send_times[c] else (self.status[4] if self.status else 0)
                self.status = (arrival, raw[1] * self._vel_scale, raw[3] * self._cur_scale, flags, echo)
                self.received["status"] += 1
            if k == len(ids) - 1:
                at = min(self._tpdo_at[1:]) if len(ids) > 1 else arrival
                force = self._lc_scale * (raw[4] - self._lc_zero) if self.force_from_drive else math.nan
                lc = self.can_lc
                if lc is not None and lc.latest is not None:
                    at = min(at, lc.latest[0])
                    force = lc.latest[1]
                self.sensors = (at, force, raw[2] * self._pos_scale)
                self.received["sensors"] += 1
        elif aid == self._lc_id and self.can_lc is not None:
            self.can_lc.handle(msg.data, arrival)
        elif aid == self.hb_id:
            self.drive_hb_s = arrival
            state = msg.data[0] & 0x7F if len(msg.data) else -1
            self.drive_nmt = state
            if self._up and state != NMT_OPERATIONAL:
                self._latch(f"the drive left NMT operational (heartbeat state 0x{state:02X})")
        elif aid == self.emcy_id:
            code, register, extra = cia.decode_emcy(msg.data)
            self.emcy_frames += 1
            if code != 0:  # 0x0000 is "error reset / no error": a fault here is never cleared by it
                self._latch(cia.describe_emcy(code, register, extra))
        elif aid == self.sdo_tx_id:
            self.network.notify(aid, msg.data, msg.timestamp)
        else:
            self.received["other"] += 1

    # --- start-up -----------------------------------------------------------------------------
    def bring_up(self, timeout_s: float, where: str, source: str, max_counter_lag: int = 5) -> None:
        cfg = self.cfg
        node = self.node
        deadline = time.perf_counter() + max(timeout_s, 0.1)
        name = f"node {cfg.node_id} on {where}"

        def fail(step: str, why: str) -> ExoError:
            return ExoError(
                f"{source}: CiA 402 start-up of {name} failed at {step} ({why}); the drive was not enabled."
            )

        def sdo(step: str, fn: Any) -> Any:
            try:
                return fn()
            except Exception as err:
                raise fail(step, f"{type(err).__name__}: {err}") from None

        def wait(step: str, ok: Any) -> None:
            while not ok():
                if time.perf_counter() > deadline:
                    raise fail(step, f"statusword 0x{self.statusword:04X}, {cia.state_of(self.statusword)}")
                time.sleep(0.001)

        node.nmt.send_command(0x80)  # NMT enter pre-operational
        device = sdo("reading 1000h device type by SDO (the drive did not answer)", lambda: node.sdo[0x1000].raw)
        if device & 0xFFFF != 402:
            raise fail("1000h device type", f"0x{device:08X} is not a CiA 402 device")
        ident = {"vendor_id": 0, "product_code": 0, "revision": 0, "serial": 0}
        for sub, key in enumerate(ident, start=1):
            ident[key] = int(sdo(f"reading 1018h:{sub} identity", lambda s=sub: node.sdo[0x1018][s].raw))
        self.ident = ident
        sw = int(sdo("reading 6041h statusword", lambda: node.sdo[0x6041].raw))
        self.statusword = sw
        if sw & cia.SW_FAULT:
            code = (
                sdo("reading 603Fh error code", lambda: node.sdo[0x603F].raw) if 0x603F in node.object_dictionary else 0
            )
            if not self.reset_fault:
                raise ExoError(
                    f"{source}: the drive ({name}) is in fault (statusword 0x{sw:04X}, "
                    f"{cia.describe_emcy(int(code), 0)}); find the cause, then reset it with "
                    "exo run-trial --reset-drive-fault (a fault is never reset without the operator)."
                )
            for cw in (cia.CW_DISABLE_VOLTAGE, cia.CW_FAULT_RESET):  # the rising edge of bit 7
                sdo("fault reset by SDO (6040h)", lambda c=cw: node.sdo.download(0x6040, 0, struct.pack("<H", c)))
        sdo("writing 6060h modes of operation", lambda: node.sdo[0x6060].__setattr__("raw", cfg.mode_code))
        hb_ms = round(cfg.heartbeat_s * 1e3)
        timeout_ms = round(cfg.consumer_timeout_s * 1e3)
        sdo("writing 1017h producer heartbeat time", lambda: node.sdo[0x1017].__setattr__("raw", hb_ms))
        self._consumer = (cfg.host_node_id << 16) | timeout_ms  # written by arm(), just before the trial
        sdo("writing 1016h:1 = 0 (consumer off during set-up)", lambda: node.sdo[0x1016][1].__setattr__("raw", 0))
        sdo("the PDO mapping (SDO writes of 1400h-1A03h)", self._map_pdos)
        node.nmt.send_command(0x01)  # NMT start remote node
        t_op = time.perf_counter()
        while not (self.drive_nmt == NMT_OPERATIONAL and self.drive_hb_s > t_op):
            if time.perf_counter() > deadline:
                raise fail("NMT operational", f"no heartbeat in the operational state (last state {self.drive_nmt})")
            time.sleep(0.001)
        wait("the first TPDO answer to SYNC", lambda: self.status is not None and self.status[0] > t_op)
        wait("the first load-cell TPDO", lambda: self.sensors is not None and self.sensors[0] > t_op)
        if self.statusword & cia.SW_FAULT:
            raise fail("operational", "the drive reports a fault")
        steps = (
            (cia.CW_SHUTDOWN, cia.READY),
            (cia.CW_SWITCH_ON, cia.SWITCHED_ON),
            (cia.CW_ENABLE, cia.OPERATION_ENABLED),  # with a zero target (mode 0 sends 0)
            (cia.CW_SWITCH_ON, cia.SWITCHED_ON),  # back to no torque until the loop enables
        )
        for cw, state in steps:
            self._cw_idle = cw
            wait(f"controlword 0x{cw:04X} -> {state}", lambda s=state: cia.state_of(self.statusword) == s)
        self._faults.clear()  # what came before the start-up (a fault reset) is not this trial's
        self._fault_flag = 0
        self._up = True

    def arm(self, source: str) -> None:
        """1016h:1 = host node id << 16 | consumer time (ms): from now on the drive stops the
        motor itself when the host's heartbeat is missing that long (the host died)."""
        self.bus.send(self._hb_msg)  # a fresh heartbeat first: the consumer starts from it
        self._hb_due = time.perf_counter() + self._hb_period
        try:
            self.node.sdo[0x1016][1].raw = self._consumer
        except Exception as err:
            raise ExoError(
                f"{source}: CiA 402: writing the drive's heartbeat consumer 1016h:1 failed ({err}); "
                "the drive was not enabled."
            ) from None
        self._armed = True

    def _map_pdos(self) -> None:
        node = self.node
        node.tpdo.read(from_od=True)
        node.rpdo.read(from_od=True)
        for k, m in node.tpdo.map.items():
            group = self.tpdo_groups[k - 1] if k <= len(self.tpdo_groups) else None
            m.clear()
            if group:
                for index, sub in group:
                    m.add_variable(index, sub)
                m.cob_id = self.tpdo_ids[k - 1]
                m.trans_type = 1  # synchronous, every SYNC
                m.enabled = True
            else:
                m.enabled = False
            m.save()
        for k, m in node.rpdo.map.items():
            m.clear()
            if k == 1:
                m.add_variable(*CONTROLWORD)
                m.add_variable(*TARGET_VELOCITY)
                m.cob_id = self.rpdo_id
                m.trans_type = 1  # applied at the next SYNC
                m.enabled = True
            else:
                m.enabled = False
            m.save()

    # --- records ------------------------------------------------------------------------------
    def identity(self) -> dict[str, Any]:
        try:
            digest = hashlib.sha256(self.eds_path.read_bytes()).hexdigest()
        except OSError:
            digest = ""
        return {
            "protocol": PROTOCOL,
            "node_id": self.cfg.node_id,
            "mode": self.cfg.mode,
            "eds": str(self.eds_path),
            "eds_sha256": digest,
            **{k: int(v) for k, v in self.ident.items()},
        }

    def stats(self) -> dict[str, Any]:
        return {**super().stats(), "emcy": self.emcy_frames, "faults": list(self._faults)}

    def close(self) -> None:
        """The host leaves on purpose: the drive's consumer of its heartbeat off (1016h:1 = 0),
        NMT pre-operational, then the bus released. (Killed, it never gets here: the consumer
        then stops the motor.)"""
        if self._sdo_stop is not None:
            self._sdo_stop.join(timeout=1.0)
        self.hand_back()
        if self._up:
            self._up = False
            try:
                self.bus.send(self._hb_msg)  # still here: the consumer is switched off next
                self.node.sdo[0x1016][1].raw = 0
            except Exception as err:
                self.last_send_error = f"SDO 1016h:1 = 0: {err}"
            try:
                self.node.nmt.send_command(0x80)
            except Exception as err:
                self.last_send_error = f"NMT pre-operational: {err}"
        self._close_thread()
        self._shutdown_bus()


def _od_var(od: Any, obj: tuple[int, int]) -> Any:
    index, sub = obj
    if index not in od:
        return None
    entry = od[index]
    if hasattr(entry, "data_type") and sub == 0:
        return entry
    try:
        return entry[sub]
    except (KeyError, TypeError):
        return None
