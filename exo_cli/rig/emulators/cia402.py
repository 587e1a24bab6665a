"""A CiA 402 drive with the simulated plant inside (``exo emulate-rig --drive cia402``, design/drives.md).

The slave is ``canopen``'s :class:`canopen.LocalNode` with the emulator's own EDS
(``exo_cia402_drive.eds`` beside this file: only the objects it implements): the library's SDO
server answers the host's set-up (1000h, 1018h, 6041h, 6060h, 1016h, 1017h, the PDO mapping)
and its NMT slave follows the host's NMT commands. What the library does not do, done here:

* SYNC: LocalNode answers none. The receive thread applies the last RPDO (controlword, target
  velocity; synchronous, CiA 301 transmission type 1) at each SYNC and answers with the TPDOs
  the host mapped (read from the node's object store when it enters NMT operational);
* the heartbeat producer (1017h) runs in the physics thread, not as the library's
  ``send_periodic`` task (which stops for good at its first failed send);
* the heartbeat consumer (1016h): a host heartbeat missing for its consumer time puts the
  drive into fault with EMCY 0x8130 (life guard or heartbeat error), motor disabled;
* the CiA 402 state machine (controlword by RPDO or SDO; quick stop ramps to zero velocity for
  :data:`QUICK_STOP_S`, then switch on disabled, as 605Ah = 2), torque only in operation enabled.

The plant loop, the IMU line and the subject's cues are :class:`~exo_cli.rig.emulator.RigEmulator`'s.
Fault switches (:data:`FAULTS`): ``emcy`` (an EMCY frame, then fault), ``fault_state`` (the
statusword's fault bit without an EMCY), ``heartbeat_stop`` (the drive's heartbeat stops),
``drive_silent`` (no TPDOs), ``sensors_silent`` (the TPDOs after the first stop), and the
IMU and load-cell switches of the exo-rig-v1 emulator.
"""

from __future__ import annotations

import math
import struct
import time
from importlib import resources
from pathlib import Path
from typing import Any

from exo_cli.plant.base import FLAG_FAULT
from exo_cli.rig.drives import emcy as cia
from exo_cli.rig.emulator import FAULTS as RIG_FAULTS
from exo_cli.rig.emulator import RigEmulator

EDS_NAME = "exo_cia402_drive.eds"
QUICK_STOP_S = 0.005  #: the emulated quick-stop ramp (a motor at 1500 rpm stopped in 5 ms)
SYNC_ID = 0x080
EMCY_HEARTBEAT = 0x8130  #: CiA 301: life guard or heartbeat error
FAULTS = (
    "emcy",  # an EMCY frame (code, register), then the fault state: motor disabled
    "fault_state",  # the statusword's fault bit, no EMCY
    "heartbeat_stop",  # the drive's own heartbeat (1017h) stops
    "drive_silent",  # no TPDOs any more (the drive keeps applying commands)
    "sensors_silent",  # the TPDOs after TPDO1 stop
    *(f for f in RIG_FAULTS if f.startswith("imu_") or f == "force_spike"),
)
#: the emulated drive's units (its EDS): the rig file's [drive.cia402] must say the same
VELOCITY_PER_RAD_S = 60.0 / (2 * math.pi)  #: rpm
POSITION_PER_RAD = 4096 / (2 * math.pi)  #: increments of a 1024-line encoder, quadrature
RATED_CURRENT_A = 2.0  #: 6075h 2000 mA; 6078h is per mille of it: 500 units per A
NEWTON_PER_UNIT = 0.01  #: 2100h:01 analogue input, 0.01 N per unit
#: the objects the emulated drive's TPDOs can carry (the order of _on_sync's values)
VALUE_OBJECTS = [(0x6041, 0), (0x606C, 0), (0x6064, 0), (0x6078, 0), (0x2100, 1), (0x6061, 0), (0x603F, 0)]
_STRUCT = {0x1: "?", 0x2: "b", 0x3: "h", 0x4: "i", 0x5: "B", 0x6: "H", 0x7: "I", 0x8: "f"}


def eds_path() -> Path:
    """The emulated drive's EDS inside the installed package."""
    return Path(str(resources.files("exo_cli.rig.emulators").joinpath(EDS_NAME)))


class Cia402Emulator(RigEmulator):
    """The drive of a CiA 402 rig on ``bus`` and the IMU on a serial line (module docstring)."""

    def __init__(
        self, bus: Any, protocol: Any, subject: Any, *, node_id: int = 1, consumer_min_s: float = 0.0, **kwargs: Any
    ) -> None:
        import canopen

        kwargs.setdefault("watchdog_s", 1e9)  # no exo-rig-v1 watchdog: the heartbeat consumer instead
        super().__init__(bus, protocol, subject, **kwargs)
        self.node_id = node_id
        #: the consumer time is never shorter than this (tests of the host's own heartbeat watch
        #: on a machine that stalls for longer than the design's 20 ms; 0: as the host wrote it)
        self.consumer_min_s = consumer_min_s
        self.network = canopen.Network(bus)  # fed by this emulator's receive thread (notify)
        node: Any = canopen.LocalNode(node_id, str(eds_path()))
        self.node = node
        self.network.add_node(node)
        node._write_callbacks.remove(node.nmt.on_write)  # 1017h: our producer, not send_periodic
        node.add_write_callback(self._on_sdo_write)
        node.add_read_callback(self._on_sdo_read)
        self.node.nmt.state = "PRE-OPERATIONAL"
        self.state = cia.SWITCH_ON_DISABLED
        self.error_code = 0
        self.mode = 0
        self._rpdo: tuple[int, int] = (0, 0)  #: (controlword, target) of the last RPDO, applied at SYNC
        self._prev_cw = 0
        self._target = 0
        self._qs_since = 0.0
        self._hb_ms = 0
        self._hb_due = 0.0
        self._consumer: tuple[int, float] = (0, 0.0)  #: (host node id, timeout s); 0: off
        self.host_hb_s = 0.0  #: last host heartbeat (perf_counter) while the consumer runs
        self.last_host_hb_s = 0.0  #: and the last one ever (kept when the consumer trips)
        self._entries = 0  #: entries into operation enabled this session (the first is the host's check)
        self._tpdos: list[tuple[int, struct.Struct, list[int]]] = []
        self._rpdo_map: tuple[struct.Struct, int, int] | None = None
        #: when the heartbeat consumer disabled the drive (perf_counter), for the host-death test
        self.consumer_tripped_s: float | None = None
        self.consumer_gap_s = 0.0  #: how long the host's heartbeat had been missing then
        self.syncs = 0
        #: (perf_counter, controlword, new state) of every state change by a controlword
        self.transitions: list[tuple[float, int, str]] = []
        self.enables: list[float] = []  #: each session's enable (perf_counter), kept across sessions
        self.last_tpdo_s = 0.0  #: when the last TPDO left (perf_counter): the last good frame
        self.last_hb_sent_s = 0.0  #: when the last heartbeat left
        self.tpdo_frames = 0
        self.emcy_sent: list[int] = []

    # --- the exo-rig-v1 emulator's session state, without its re-arm latch ---------------------
    def _new_session_state(self) -> None:
        super()._new_session_state()
        self._latched = False
        self._wd_flag = False
        self._entries = 0
        if getattr(self, "state", None) in (cia.FAULT, cia.FAULT_REACTION):
            self._fault_flags = FLAG_FAULT  # a fault outlives the session: only the operator resets it

    # --- fault switches ---------------------------------------------------------------------
    def inject(self, fault: str, **options: Any) -> float:
        if fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r} (known: {', '.join(FAULTS)})")
        if fault in RIG_FAULTS:
            return super().inject(fault, **options)
        now = time.perf_counter()
        self._faults[fault] = options
        self.stats.injected[fault] = now
        self.stats.effect.pop(fault, None)
        if fault == "emcy":
            self._enter_fault(int(options.get("code", 0x2310)), int(options.get("register", 0x03)))
            self._effect("emcy")
        elif fault == "fault_state":
            self._enter_fault(0, 0, emcy=False)
        return now

    def inject_after_enable(self, fault: str, after_s: float, **options: Any) -> None:
        if fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r} (known: {', '.join(FAULTS)})")
        from exo_cli.rig.emulator import _Schedule

        self._schedules.append(_Schedule(fault, after_s, options))

    def _enter_fault(self, code: int, register: int, *, emcy: bool = True) -> None:
        self.state = cia.FAULT
        self.error_code = code
        self._fault_flags = FLAG_FAULT  # the plant loop applies no torque (RigEmulator)
        if emcy:
            self.emcy_sent.append(code)
            try:
                self.node.emcy.send(code, register)
            except Exception:
                self.stats.send_errors += 1

    # --- SDO ----------------------------------------------------------------------------------
    def _on_sdo_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == 0x1017:
            (self._hb_ms,) = struct.unpack_from("<H", data)
        elif index == 0x1016 and subindex == 1:
            (v,) = struct.unpack_from("<I", data)
            node, ms = (v >> 16) & 0x7F, v & 0xFFFF
            self._consumer = (node, max(ms / 1e3, self.consumer_min_s)) if node and ms else (0, 0.0)
            self.host_hb_s = 0.0  # the consumer starts at the first heartbeat received (CiA 301)
        elif index == 0x6040:
            (cw,) = struct.unpack_from("<H", data)
            with self._lock:
                self._controlword(cw, time.perf_counter())
        elif index == 0x6060:
            self.mode = struct.unpack_from("<b", data)[0]

    def _on_sdo_read(self, index: int, subindex: int, od: Any) -> int | None:
        if index == 0x6041:
            return self.statusword()
        if index == 0x603F:
            return self.error_code
        if index == 0x6061:
            return self.mode
        return None

    def statusword(self) -> int:
        return cia.STATUSWORD[self.state] | 0x0200 | (0x0010 if self.state != cia.SWITCH_ON_DISABLED else 0)

    # --- the state machine (CiA 402-2) --------------------------------------------------------
    def _controlword(self, cw: int, now: float) -> None:
        before = self.state
        self._apply_controlword(cw, now)
        if self.state != before and len(self.transitions) < 10_000:
            self.transitions.append((now, cw, self.state))

    def _apply_controlword(self, cw: int, now: float) -> None:
        s = self.state
        rising_reset = bool(cw & 0x80) and not (self._prev_cw & 0x80)
        self._prev_cw = cw
        if s in (cia.FAULT, cia.FAULT_REACTION):
            if rising_reset and s == cia.FAULT:  # only on the operator's reset (never by itself)
                self.state = cia.SWITCH_ON_DISABLED
                self.error_code = 0
                self._fault_flags = 0
                self._faults.pop("emcy", None)
                self._faults.pop("fault_state", None)
            return
        if not cw & 0x02:  # disable voltage
            self.state = cia.SWITCH_ON_DISABLED
        elif not cw & 0x04:  # quick stop
            if s == cia.OPERATION_ENABLED:
                self.state, self._qs_since = cia.QUICK_STOP_ACTIVE, now
            elif s in (cia.READY, cia.SWITCHED_ON):
                self.state = cia.SWITCH_ON_DISABLED
        elif not cw & 0x01:  # shutdown
            if s in (cia.SWITCH_ON_DISABLED, cia.SWITCHED_ON, cia.OPERATION_ENABLED):
                self.state = cia.READY
        elif not cw & 0x08:  # switch on / disable operation
            if s in (cia.READY, cia.OPERATION_ENABLED):
                self.state = cia.SWITCHED_ON
        elif s == cia.SWITCHED_ON:  # enable operation
            self.state = cia.OPERATION_ENABLED
            self._entries += 1
            if self._entries >= 2 and self.enabled_since is None:
                self.enabled_since = now  # the trial's enable (the first was the host's start-up check)
                self.enables.append(now)

    def _torque(self) -> tuple[int, float, float]:
        """The plant loop's command (mode, velocity rad/s, current A) in the drive's state."""
        if self.state == cia.OPERATION_ENABLED and self.mode in (9, 3):
            return 1, self.direction * self._target / VELOCITY_PER_RAD_S, 0.0
        if self.state == cia.QUICK_STOP_ACTIVE:
            return 1, 0.0, 0.0
        return 0, 0.0, 0.0

    # --- threads ------------------------------------------------------------------------------
    def _rx_run(self) -> None:
        bus = self.bus
        nid = self.node_id
        rpdo_id, sdo_rx = 0x200 + nid, 0x600 + nid
        perf = time.perf_counter
        while not self._stop.is_set():
            try:
                msg = bus.recv(0.01)
            except Exception:
                if self._stop.wait(0.01):
                    break
                continue
            if msg is None or msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
                continue
            aid = msg.arbitration_id
            now = perf()
            try:
                if aid == SYNC_ID:
                    with self._lock:
                        self._on_sync(now)
                elif aid == rpdo_id:
                    m = self._rpdo_map
                    if m is not None:
                        v = m[0].unpack_from(msg.data)
                        self._rpdo = (int(v[m[1]]) if m[1] >= 0 else 0, int(v[m[2]]) if m[2] >= 0 else 0)
                elif aid == 0 or aid == sdo_rx:
                    before = self.node.nmt.state
                    self.network.notify(aid, msg.data, msg.timestamp)
                    if aid == 0 and self.node.nmt.state != before and self.node.nmt.state == "OPERATIONAL":
                        self._read_mapping()
                elif self._consumer[0] and aid == 0x700 + self._consumer[0]:
                    self.host_hb_s = self.last_host_hb_s = now
            except Exception:
                self.stats.bad_commands += 1

    def _read_mapping(self) -> None:
        """The PDOs as the host mapped them by SDO (the node's own object store)."""
        sdo: Any = self.node.sdo
        od: Any = self.node.object_dictionary

        def mapped(map_index: int) -> list[tuple[int, int]]:
            n = int(sdo[map_index][0].raw)
            out = []
            for k in range(1, n + 1):
                v = int(sdo[map_index][k].raw)
                out.append((v >> 16, (v >> 8) & 0xFF))
            return out

        def fmt(objs: list[tuple[int, int]]) -> struct.Struct:
            codes = []
            for index, sub in objs:
                e = od[index]
                var = e if hasattr(e, "data_type") else e[sub]
                codes.append(_STRUCT[var.data_type])
            return struct.Struct("<" + "".join(codes))

        tpdos = []
        for k in range(4):
            cob = int(sdo[0x1800 + k][1].raw)
            objs = mapped(0x1A00 + k)
            if cob & 0x80000000 or not objs:
                continue
            slots = [VALUE_OBJECTS.index(o) if o in VALUE_OBJECTS else -1 for o in objs]
            tpdos.append((cob & 0x7FF, fmt(objs), slots))
        self._tpdos = tpdos
        cob = int(sdo[0x1400][1].raw)
        objs = mapped(0x1600)
        if objs and not cob & 0x80000000:
            at = [objs.index(o) if o in objs else -1 for o in ((0x6040, 0), (0x60FF, 0))]
            self._rpdo_map = (fmt(objs), at[0], at[1])
        else:
            self._rpdo_map = None

    def _on_sync(self, now: float) -> None:
        """Apply the last RPDO (synchronous), then answer with the TPDOs (design/drives.md)."""
        self.syncs += 1
        if self.node.nmt.state != "OPERATIONAL":
            return
        self.stats.commands += 1
        self._last_cmd_s = now
        if not self._active:
            self._active = True
            self.stats.sessions += 1
        cw, target = self._rpdo
        self._controlword(cw, now)
        self._target = target
        self._cmd = self._torque()
        faults = self._faults
        if "drive_silent" in faults:
            self._effect("drive_silent")
            return
        vel, cur, force, pos, _ = self._snap
        d = self.direction
        spike = faults.get("force_spike")
        if spike is not None:
            if now < self._spike_until:
                force += float(spike["spike_n"])
                self._effect("force_spike")
            else:
                faults.pop("force_spike", None)
        # the values of the objects a TPDO may carry, in VALUE_OBJECTS' order (_read_mapping)
        vals = (
            self.statusword(),
            _int(d * vel * VELOCITY_PER_RAD_S, 31),
            _int(d * pos * POSITION_PER_RAD, 31),
            _int(d * cur / RATED_CURRENT_A * 1000.0, 15),
            _int(force / NEWTON_PER_UNIT, 31),
            self.mode,
            self.error_code,
        )
        message = self._message
        silent = "sensors_silent" in faults
        for k, (cob, fmt, slots) in enumerate(self._tpdos):
            if k > 0 and silent:
                self._effect("sensors_silent")
                break
            try:
                data = fmt.pack(*[vals[i] if i >= 0 else 0 for i in slots])
                self.bus.send(message(arbitration_id=cob, data=data, is_extended_id=False))
                self.tpdo_frames += 1
                self.last_tpdo_s = now
            except Exception:
                self.stats.send_errors += 1
        if "fault_state" in faults:
            self._effect("fault_state")
        self.stats.replies += 1

    def _physics_tick(self, now: float, wall_ticks: int) -> None:
        # the heartbeat producer (1017h) and consumer (1016h), then the plant loop's tick
        if self._hb_ms and now >= self._hb_due and self.node.nmt.state != "INITIALISING":
            self._hb_due = now + self._hb_ms / 1e3
            if "heartbeat_stop" in self._faults:
                self._effect("heartbeat_stop")
            else:
                state = {"OPERATIONAL": 0x05, "STOPPED": 0x04}.get(self.node.nmt.state, 0x7F)
                try:
                    msg = self._message(arbitration_id=0x700 + self.node_id, data=bytes([state]), is_extended_id=False)
                    self.bus.send(msg)
                    self.last_hb_sent_s = now
                except Exception:
                    self.stats.send_errors += 1
        host, timeout = self._consumer
        if host and self.host_hb_s and now - self.host_hb_s > timeout and self.state != cia.FAULT:
            self.consumer_tripped_s = now
            self.consumer_gap_s = now - self.host_hb_s
            self._enter_fault(EMCY_HEARTBEAT, 0x11)  # generic + communication
            self.host_hb_s = 0.0
        if self.state == cia.QUICK_STOP_ACTIVE and now - self._qs_since >= QUICK_STOP_S:
            self.state = cia.SWITCH_ON_DISABLED  # 605Ah = 2: quick stop ramp, then switch on disabled
        self._cmd = self._torque()
        super()._physics_tick(now, wall_ticks)


def _int(value: float, bits: int) -> int:
    if not math.isfinite(value):
        return 0
    limit = (1 << bits) - 1
    v = int(round(value))
    return limit if v > limit else (-limit if v < -limit else v)


def check_rig_matches(rig: Any) -> list[str]:
    """Lines telling where the rig file's ``[drive.cia402]`` differs from the emulated drive (its
    EDS, its units), so that a dry run does not silently run on wrong conversions."""
    cfg = rig.config.drive.cia402
    out = []
    from exo_cli.rig.drives.config import resolve

    eds = resolve(cfg.eds, rig.path.parent)
    try:
        same = eds.read_bytes() == eds_path().read_bytes()
    except OSError:
        same = False
    if not same:
        out.append(f'note: set drive.cia402.eds = "{eds_path()}" (the emulated drive\'s EDS) in {rig.path}')
    for key, value in (
        ("velocity_per_rad_s", VELOCITY_PER_RAD_S),
        ("position_per_rad", POSITION_PER_RAD),
        ("current_per_a", 1000.0 / RATED_CURRENT_A),
    ):
        if not math.isclose(getattr(cfg, key), value, rel_tol=1e-3):
            said = getattr(cfg, key)
            out.append(f"note: the emulated drive has drive.cia402.{key} = {value:.6g} ({rig.path} says {said:g})")
    lc = rig.config.load_cell
    if lc.source == "cia402" and (lc.object.replace(" ", "").lower() not in ("0x2100:1", "0x2100:0x01")):
        out.append(
            f'note: the emulated load cell is load_cell.object = "0x2100:1", newton_per_unit = {NEWTON_PER_UNIT}'
        )
    if lc.source != "cia402":
        out.append('note: the emulated drive reports the load cell in 2100h:01: set [load_cell] source = "cia402"')
    return out
