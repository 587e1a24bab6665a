"""An ODrive on CAN Simple (``protocol = "odrive-cansimple"``, ``design/drives.md``).

Frames from the DBC file (``exo_cli/rig/odrive_cansimple.dbc``, written for this toolkit from
ODrive's public protocol documentation, firmware 0.6.x message set; or the rig file's
``[drive.odrive] dbc``): identifier = node_id << 5 | command, each layout encoded and decoded
with the DBC's struct fast path (``exo_cli.rig.dbc.codec_for``).

Start-up (one sentence naming the step that failed; the axis left idle): Get_Version and Address
by remote frame (firmware and serial, for the trial file), a Heartbeat without axis error,
Set_Controller_Mode (velocity control, passthrough input), Set_Axis_State closed loop with a zero
input and back to idle, each confirmed by the Heartbeat's axis state. The load cell is not the
ODrive's: ``[load_cell] source = "can"`` (an amplifier's frame on the same bus) or ``"nidaqmx"``.

Each tick: Set_Input_Vel (turns/s at the motor: 1 turn/s = 2 pi rad/s), after Set_Axis_State
when the mode changes (mode 1: closed loop, mode 0: idle); Get_Encoder_Estimates and Get_Iq
arrive cyclically at the rates configured on the ODrive (``request_each_tick``: asked for by
remote frames each tick) and become the tick's status, so the plant's drive timeout applies to
them. The Heartbeat (axis error, axis state) is watched for ``heartbeat_timeout_s``. An axis
error (decoded into the stop's reason) or a missing Heartbeat is a fault (rig-interface.md flag
bit 1); a stop sends Set_Axis_State idle. The ODrive's own watchdog (fed by every frame it
receives, ``axis.config.enable_watchdog``) stops the motor if the host dies. Errors are never
cleared here (no Clear_Errors).
"""

from __future__ import annotations

import hashlib
import math
import re
import time
from importlib import resources
from pathlib import Path
from typing import Any

from exo_cli.errors import ConfigError, ExoError
from exo_cli.plant.base import FLAG_ENABLED, FLAG_FAULT, MODE_VELOCITY
from exo_cli.rig.drives.config import resolve
from exo_cli.rig.drives.link import CanLoadCell, PolledLink

PROTOCOL = "odrive-cansimple"
DBC_NAME = "odrive_cansimple.dbc"
FIRMWARE = "0.6.x"  #: the message set the DBC follows (ODrive firmware 0.6.0-0.6.11)
IDLE, CLOSED_LOOP = 1, 8  #: ODrive AxisState
VELOCITY_CONTROL, PASSTHROUGH = 2, 1  #: ControlMode, InputMode
TWO_PI = 2.0 * math.pi
#: ODriveError bits (firmware 0.6.x, ``odrive.enums.ODriveError``)
AXIS_ERRORS = {
    0x00000001: "INITIALIZING",
    0x00000002: "SYSTEM_LEVEL",
    0x00000004: "TIMING_ERROR",
    0x00000008: "MISSING_ESTIMATE",
    0x00000010: "BAD_CONFIG",
    0x00000020: "DRV_FAULT",
    0x00000040: "MISSING_INPUT",
    0x00000100: "DC_BUS_OVER_VOLTAGE",
    0x00000200: "DC_BUS_UNDER_VOLTAGE",
    0x00000400: "DC_BUS_OVER_CURRENT",
    0x00000800: "DC_BUS_OVER_REGEN_CURRENT",
    0x00001000: "CURRENT_LIMIT_VIOLATION",
    0x00002000: "MOTOR_OVER_TEMP",
    0x00004000: "INVERTER_OVER_TEMP",
    0x00008000: "VELOCITY_LIMIT_VIOLATION",
    0x00010000: "POSITION_LIMIT_VIOLATION",
    0x01000000: "WATCHDOG_TIMER_EXPIRED",
    0x02000000: "ESTOP_REQUESTED",
    0x04000000: "SPINOUT_DETECTED",
    0x08000000: "BRAKE_RESISTOR_DISARMED",
    0x10000000: "THERMISTOR_DISCONNECTED",
    0x40000000: "CALIBRATION_ERROR",
}
AXIS_STATES = {0: "UNDEFINED", 1: "IDLE", 2: "STARTUP_SEQUENCE", 8: "CLOSED_LOOP_CONTROL"}


#: the command's bits of a CAN Simple identifier (node_id << 5 | command)
COMMAND_MASK = 0x1F


def dbc_path() -> Path:
    return Path(str(resources.files("exo_cli.rig").joinpath(DBC_NAME)))


def describe_axis_error(bits: int) -> str:
    """``ODrive axis error 0x00001000 (CURRENT_LIMIT_VIOLATION)``."""
    names = [name for bit, name in AXIS_ERRORS.items() if bits & bit]
    rest = bits & ~sum(AXIS_ERRORS)
    if rest:
        names.append(f"unknown bits 0x{rest:08X}")
    return f"ODrive axis error 0x{bits:08X} ({', '.join(names) or 'none'})"


#: a message name's axis prefix in DBC files that describe several axes (``Axis0_Heartbeat``)
_AXIS_PREFIX = re.compile(r"^Axis(\d+)_")


def load_messages(path: str | Path | None = None) -> dict[str, Any]:
    """The DBC's messages by their CAN Simple name (cantools), the shipped file unless ``path``.

    A DBC that names its messages per axis (``Axis0_Heartbeat``, ``Axis1_Heartbeat``, ... with
    the node's identifiers, as DBC files made from ODrive's message set for several axes do) gives
    each command once: the axis prefix dropped, the lowest axis kept. Identifiers are used as
    ``node_id << 5 | (frame_id & 0x1F)``: the command from the file, the node from the rig file."""
    import cantools

    p = Path(path) if path else dbc_path()
    db: Any = cantools.database.load_file(str(p), database_format="dbc", strict=True)
    out: dict[str, Any] = {}
    axis: dict[str, int] = {}
    for m in db.messages:
        match = _AXIS_PREFIX.match(m.name)
        name, n = (m.name[match.end() :], int(match.group(1))) if match else (m.name, -1)
        if name not in out or n < axis[name]:
            out[name], axis[name] = m, n
    return out


class OdriveLink(PolledLink):
    """The host's side of one ODrive axis (see the module docstring)."""

    protocol = PROTOCOL

    def __init__(self, bus: Any, rig: Any) -> None:
        from exo_cli.rig.dbc import codec_for

        super().__init__(bus, "odrive-rx")
        cfg = rig.config.drive.odrive
        self.cfg = cfg
        self.source = str(rig.path)
        self.dbc = resolve(cfg.dbc, rig.path.parent) if cfg.dbc else dbc_path()
        try:
            msgs = load_messages(self.dbc)
            self.codecs = {
                name: codec_for(msgs[name])
                for name in (
                    "Get_Version",
                    "Heartbeat",
                    "Address",
                    "Set_Axis_State",
                    "Get_Encoder_Estimates",
                    "Set_Controller_Mode",
                    "Set_Input_Vel",
                    "Get_Iq",
                )
            }
        except KeyError as err:
            raise ConfigError(f"{self.source}: the ODrive DBC {self.dbc} has no message {err}.") from None
        except Exception as err:
            raise ConfigError(f"{self.source}: cannot read the ODrive DBC {self.dbc} ({err}).") from None
        base = cfg.node_id << 5
        self.ids = {name: base | (c.frame_id & COMMAND_MASK) for name, c in self.codecs.items()}
        self._by_id = {v: k for k, v in self.ids.items()}
        lc = rig.config.load_cell
        self.force_from_drive = False
        self.can_lc = CanLoadCell(lc, rig.path.parent, self.source) if lc.source == "can" else None
        self._lc_id = self.can_lc.frame_id if self.can_lc is not None else -1
        self._vel_enc = self.codecs["Set_Input_Vel"].encode
        self._state_enc = self.codecs["Set_Axis_State"].encode
        self._vel_id, self._state_id = self.ids["Set_Input_Vel"], self.ids["Set_Axis_State"]
        self._enc_id, self._iq_id, self._hb_id = (
            self.ids["Get_Encoder_Estimates"],
            self.ids["Get_Iq"],
            self.ids["Heartbeat"],
        )
        self._dec_enc = self.codecs["Get_Encoder_Estimates"].decode
        self._dec_iq = self.codecs["Get_Iq"].decode
        self._dec_hb = self.codecs["Heartbeat"].decode
        self._hb_timeout = float(cfg.heartbeat_timeout_s)
        self.axis_error = 0
        self.axis_state = -1
        self.hb_s = 0.0
        self.iq = 0.0
        self._iq_s = 0.0
        self._requested = IDLE  #: the axis state last requested
        #: the axis state mode 0 asks for: idle, but closed loop with a zero input while the
        #: start-up checks that the axis can enter it (the keep-alive sends mode 0 meanwhile)
        self._idle_state = IDLE
        self._up = False
        self.ident: dict[str, Any] = {}
        self._replies: dict[str, tuple[float, tuple[Any, ...]]] = {}

    # --- faults -------------------------------------------------------------------------------
    def watch(self, now: float) -> int:
        if self._up and now - self.hb_s > self._hb_timeout and "Heartbeat" not in self.fault_detail():
            self._latch(
                f"ODrive Heartbeat missing for {(now - self.hb_s) * 1e3:.1f} ms "
                f"(heartbeat_timeout_s {self._hb_timeout * 1e3:.0f} ms)"
            )
        return self._fault_flag

    # --- host -> drive ------------------------------------------------------------------------
    def send(self, mode: int, velocity_ref_rad_s: float, current_ref_a: float) -> int:
        want = CLOSED_LOOP if mode == MODE_VELOCITY else self._idle_state
        if mode not in (0, MODE_VELOCITY):
            self.send_errors += 1
            self.last_send_error = f"mode {mode} is not supported by the odrive link (velocity only)"
        vel = velocity_ref_rad_s / TWO_PI if mode == MODE_VELOCITY else 0.0
        return self._send_tick(want, vel)

    def _send_tick(self, state: int, vel_turns_s: float) -> int:
        with self._send_lock:
            counter, _ = self._spend_counter()
            self._reply_done = False
            ok = True
            if state != self._requested:  # on a change only: never a silent re-enable after a drop
                ok = self._send(self._state_id, self._state_enc(state))
                self._requested = state
            ok = self._send(self._vel_id, self._vel_enc(vel_turns_s, 0.0)) and ok
            if self.cfg.request_each_tick:
                self._send(self._enc_id, b"", remote=True)
                self._send(self._iq_id, b"", remote=True)
            if not ok:
                return -1
            self.sent += 1
            return counter

    def send_stop(self) -> int:
        """Set_Axis_State idle (and a zero input, which keeps the watchdog fed)."""
        with self._send_lock:
            counter, _ = self._spend_counter()
            self._requested = IDLE
            ok = self._send(self._state_id, self._state_enc(IDLE))
            ok = self._send(self._vel_id, self._vel_enc(0.0, 0.0)) and ok
            if ok:
                self.sent += 1
            return counter if ok else -1

    # --- drive -> host ------------------------------------------------------------------------
    def _handle(self, msg: Any, arrival: float) -> None:
        aid = msg.arbitration_id
        if aid == self._enc_id:
            pos, vel = self._dec_enc(msg.data)
            c = self.counter
            flags = (FLAG_ENABLED if self.axis_state == CLOSED_LOOP else 0) | self._fault_flag
            if self.axis_error:
                flags |= FLAG_FAULT
            self.status = (arrival, float(vel) * TWO_PI, self.iq, flags, c)
            lc = self.can_lc
            force, at = math.nan, arrival
            if lc is not None and lc.latest is not None:
                at = min(at, lc.latest[0])
                force = lc.latest[1]
            if self._iq_s:
                at = min(at, self._iq_s)
            self.sensors = (at, force, float(pos) * TWO_PI)
            self.received["status"] += 1
            if arrival >= self.send_times[c]:
                self._reply_done = True
        elif aid == self._iq_id:
            _, measured = self._dec_iq(msg.data)
            self.iq = float(measured)
            self._iq_s = arrival
            self.received["sensors"] += 1
        elif aid == self._lc_id and self.can_lc is not None:
            self.can_lc.handle(msg.data, arrival)
        elif aid == self._hb_id:
            err, state, _, _ = self._dec_hb(msg.data)
            self.hb_s = arrival
            self.axis_state = int(state)
            self.axis_error = int(err)
            if self._up and err:
                self._latch(describe_axis_error(int(err)))
        elif aid in self._by_id:
            name = self._by_id[aid]
            self._replies[name] = (arrival, self.codecs[name].decode(msg.data))
        else:
            self.received["other"] += 1

    # --- start-up -----------------------------------------------------------------------------
    def bring_up(self, timeout_s: float, where: str, source: str, max_counter_lag: int = 5) -> None:
        deadline = time.perf_counter() + max(timeout_s, 0.1)
        name = f"ODrive node {self.cfg.node_id} on {where}"

        def fail(step: str, why: str) -> ExoError:
            return ExoError(f"{source}: start-up of the {name} failed at {step} ({why}); the axis was left idle.")

        def ask(msg: str) -> tuple[Any, ...]:
            t0 = time.perf_counter()
            while time.perf_counter() < deadline:
                self._send(self.ids[msg], b"", remote=True)
                for _ in range(20):
                    got = self._replies.get(msg)
                    if got is not None and got[0] > t0:
                        return got[1]
                    time.sleep(0.001)
            raise fail(f"{msg} (remote frame)", "no answer")

        v = ask("Get_Version")
        names = self.codecs["Get_Version"].names
        d = dict(zip(names, v, strict=True))
        fw = f"{d['Fw_Version_Major']}.{d['Fw_Version_Minor']}.{d['Fw_Version_Revision']}"
        hw = f"{d['Hw_Version_Major']}.{d['Hw_Version_Minor']}.{d['Hw_Version_Variant']}"
        a = dict(zip(self.codecs["Address"].names, ask("Address"), strict=True))
        self.ident = {"firmware": fw, "hardware": hw, "serial": f"{int(a['Serial_Number']):012X}"}
        if int(d["Fw_Version_Major"]) != 0 or int(d["Fw_Version_Minor"]) != 6:
            raise fail("Get_Version", f"firmware {fw}: the message set here is {FIRMWARE}'s")
        t0 = time.perf_counter()
        while not (self.hb_s > t0 and self.status is not None and self.status[0] > t0):
            if time.perf_counter() > deadline:
                what = "Heartbeat" if self.hb_s <= t0 else "Get_Encoder_Estimates"
                raise fail(f"the cyclic {what}", "none arrived: set axis.config.can.*_msg_rate_ms")
            time.sleep(0.001)
        if self.axis_error:
            raise ExoError(
                f"{source}: the {name} reports {describe_axis_error(self.axis_error)}; find the cause, then "
                "clear it (odrivetool or Clear_Errors): errors are never cleared by the toolkit."
            )
        self._send(
            self.ids["Set_Controller_Mode"], self.codecs["Set_Controller_Mode"].encode(VELOCITY_CONTROL, PASSTHROUGH)
        )
        for state in (CLOSED_LOOP, IDLE):
            self._idle_state = state
            self._send_tick(state, 0.0)
            while self.axis_state != state:
                if self.axis_error:
                    raise fail(f"Set_Axis_State {AXIS_STATES.get(state, state)}", describe_axis_error(self.axis_error))
                if time.perf_counter() > deadline:
                    raise fail(
                        f"Set_Axis_State {AXIS_STATES.get(state, state)}",
                        f"the axis stayed in {AXIS_STATES.get(self.axis_state, self.axis_state)}",
                    )
                time.sleep(0.001)
        self._requested = IDLE
        self._faults.clear()
        self._fault_flag = 0
        self._up = True

    # --- records ------------------------------------------------------------------------------
    def identity(self) -> dict[str, Any]:
        try:
            digest = hashlib.sha256(Path(self.dbc).read_bytes()).hexdigest()
        except OSError:
            digest = ""
        return {
            "protocol": PROTOCOL,
            "node_id": self.cfg.node_id,
            "message_set": f"ODrive CAN Simple, firmware {FIRMWARE}",
            "dbc": str(self.dbc),
            "dbc_sha256": digest,
            **self.ident,
        }

    def stats(self) -> dict[str, Any]:
        lc = {"load_cell_frames": self.can_lc.frames} if self.can_lc is not None else {}
        return {**super().stats(), **lc, "faults": list(self._faults)}

    def close(self) -> None:
        self.hand_back()
        self._up = False
        self._close_thread()
        self._shutdown_bus()
