"""An ODrive axis on CAN Simple with the simulated plant inside (``exo emulate-rig --drive
odrive-cansimple``, design/drives.md), and a CAN load-cell amplifier beside it.

Speaks the messages of ``exo_cli/rig/odrive_cansimple.dbc`` (firmware 0.6.x): answers the remote
frames Get_Version, Address, Get_Encoder_Estimates and Get_Iq; follows Set_Controller_Mode,
Set_Axis_State (closed loop only from idle without an axis error; errors stay until
Clear_Errors) and Set_Input_Vel; sends Heartbeat, Get_Encoder_Estimates and Get_Iq cyclically
(``axis.config.can.*_msg_rate_ms``) from the physics thread; its watchdog (fed by every frame it
receives, ``axis.config.watchdog_timeout``) sets WATCHDOG_TIMER_EXPIRED and idles the axis.
The load cell (the ODrive has none) is the amplifier frame of ``load_cell_amplifier.dbc``
(0x300, 0.01 N per bit) at every physics tick. The plant loop, the IMU line and the subject's
cues are :class:`~exo_cli.rig.emulator.RigEmulator`'s.

Fault switches (:data:`FAULTS`): ``axis_error`` (bits, default CURRENT_LIMIT_VIOLATION: the axis
idles and the Heartbeat carries it), ``heartbeat_stop``, ``drive_silent`` (no encoder estimates
or Iq), ``sensors_silent`` (the amplifier stops), and the IMU and load-cell switches of the
exo-rig-v1 emulator.
"""

from __future__ import annotations

import math
import time
from importlib import resources
from pathlib import Path
from typing import Any

from exo_cli.plant.base import FLAG_FAULT
from exo_cli.rig.dbc import codec_for
from exo_cli.rig.drives.odrive import CLOSED_LOOP, COMMAND_MASK, IDLE, TWO_PI, load_messages
from exo_cli.rig.emulator import FAULTS as RIG_FAULTS
from exo_cli.rig.emulator import RigEmulator, _Schedule

AMPLIFIER_DBC = "load_cell_amplifier.dbc"
WATCHDOG_TIMER_EXPIRED = 0x01000000
CURRENT_LIMIT_VIOLATION = 0x00001000
FAULTS = (
    "axis_error",
    "heartbeat_stop",
    "drive_silent",
    "sensors_silent",
    *(f for f in RIG_FAULTS if f.startswith("imu_") or f == "force_spike"),
)


def amplifier_dbc() -> Path:
    return Path(str(resources.files("exo_cli.rig.emulators").joinpath(AMPLIFIER_DBC)))


class OdriveEmulator(RigEmulator):
    """One ODrive axis and a load-cell amplifier on ``bus``, the IMU on a serial line."""

    def __init__(
        self,
        bus: Any,
        protocol: Any,
        subject: Any,
        *,
        node_id: int = 0,
        heartbeat_ms: float = 5.0,
        encoder_ms: float = 1.0,
        watchdog_timeout_s: float = 0.05,
        serial: int = 0x3A5E_0000_0001,
        firmware: tuple[int, int, int] = (0, 6, 11),
        **kwargs: Any,
    ) -> None:
        kwargs.setdefault("watchdog_s", 1e9)  # no exo-rig-v1 watchdog: the ODrive's own instead
        super().__init__(bus, protocol, subject, **kwargs)
        import cantools

        self.node_id = node_id
        msgs = load_messages()
        self.od = {name: codec_for(m) for name, m in msgs.items()}
        self.ids = {name: node_id << 5 | (m.frame_id & COMMAND_MASK) for name, m in msgs.items()}
        amp: Any = cantools.database.load_file(str(amplifier_dbc()), database_format="dbc", strict=True)
        self.amp = codec_for(amp.get_message_by_name("LoadCell"))
        self.heartbeat_s = heartbeat_ms / 1e3
        self.encoder_s = encoder_ms / 1e3
        self.odrive_watchdog_s = watchdog_timeout_s
        self.serial = serial
        self.firmware = firmware
        self.axis_state = IDLE
        self.axis_error = 0
        self.control = (0, 0)
        self._input_vel = 0.0  #: turns/s
        self._last_rx_s = 0.0
        self._hb_due = self._enc_due = 0.0
        self.watchdog_tripped_s: float | None = None
        self.enables: list[float] = []
        self.last_hb_sent_s = 0.0
        self.last_enc_s = 0.0
        self.frames_out = 0

    def _new_session_state(self) -> None:
        super()._new_session_state()
        self._closed_loops = 0
        self._latched = False
        self._wd_flag = False
        if getattr(self, "axis_error", 0):
            self._fault_flags = FLAG_FAULT  # an axis error outlives the session: Clear_Errors only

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
        if fault == "axis_error":
            self._error(int(options.get("bits", CURRENT_LIMIT_VIOLATION)))
        return now

    def inject_after_enable(self, fault: str, after_s: float, **options: Any) -> None:
        if fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r} (known: {', '.join(FAULTS)})")
        self._schedules.append(_Schedule(fault, after_s, options))

    def _error(self, bits: int) -> None:
        self.axis_error |= bits
        self.axis_state = IDLE
        self._fault_flags = FLAG_FAULT

    # --- receive ------------------------------------------------------------------------------
    def _rx_run(self) -> None:
        bus = self.bus
        node = self.node_id
        perf = time.perf_counter
        ids = self.ids
        while not self._stop.is_set():
            try:
                msg = bus.recv(0.01)
            except Exception:
                if self._stop.wait(0.01):
                    break
                continue
            if msg is None or msg.is_extended_id or msg.is_error_frame or msg.arbitration_id >> 5 != node:
                continue
            now = perf()
            aid = msg.arbitration_id
            try:
                with self._lock:
                    self._last_rx_s = now  # every frame feeds the watchdog (ODrive)
                    if msg.is_remote_frame:
                        self._answer(aid, now)
                    elif aid == ids["Set_Input_Vel"]:
                        self._input_vel = float(self.od["Set_Input_Vel"].decode(msg.data)[0])
                        self._on_command_frame(now)
                    elif aid == ids["Set_Axis_State"]:
                        self._set_state(int(self.od["Set_Axis_State"].decode(msg.data)[0]), now)
                    elif aid == ids["Set_Controller_Mode"]:
                        c = self.od["Set_Controller_Mode"].decode(msg.data)
                        self.control = (int(c[0]), int(c[1]))
                    elif aid == ids["Clear_Errors"]:
                        self.axis_error = 0
                        self._fault_flags = 0
                        self._faults.pop("axis_error", None)
            except Exception:
                self.stats.bad_commands += 1

    def _on_command_frame(self, now: float) -> None:
        self.stats.commands += 1
        self._last_cmd_s = now
        if not self._active:
            self._active = True
            self.stats.sessions += 1
        self._cmd = self._torque()

    def _set_state(self, state: int, now: float) -> None:
        if state == CLOSED_LOOP and self.axis_state == IDLE and not self.axis_error:
            self.axis_state = CLOSED_LOOP
            # the trial's enable: the second closed loop of a session (the first is the start-up check)
            self._closed_loops += 1
            if self._closed_loops >= 2 and self.enabled_since is None:
                self.enabled_since = now
                self.enables.append(now)
        elif state == IDLE:
            self.axis_state = IDLE
        self._cmd = self._torque()

    def _torque(self) -> tuple[int, float, float]:
        if self.axis_state == CLOSED_LOOP and not self.axis_error:
            return 1, self.direction * self._input_vel * TWO_PI, 0.0
        return 0, 0.0, 0.0

    def _answer(self, aid: int, now: float) -> None:
        ids = self.ids
        if aid == ids["Get_Version"]:
            fw = self.firmware
            self._out("Get_Version", (2, 4, 0, 1, fw[0], fw[1], fw[2], 0))
        elif aid == ids["Address"]:
            self._out("Address", (self.node_id, self.serial))
        elif aid == ids["Get_Encoder_Estimates"]:
            self._estimates(now)
        elif aid == ids["Get_Iq"]:
            self._iq()

    def _out(self, name: str, values: tuple[Any, ...]) -> None:
        c = self.od[name]
        try:
            data = c.encode(*values)
            self.bus.send(self._message(arbitration_id=self.ids[name], data=data, is_extended_id=False))
            self.frames_out += 1
        except Exception:
            self.stats.send_errors += 1

    def _estimates(self, now: float) -> None:
        if "drive_silent" in self._faults:
            self._effect("drive_silent")
            return
        vel, _, _, pos, _ = self._snap
        d = self.direction
        self._out("Get_Encoder_Estimates", (d * pos / TWO_PI, d * vel / TWO_PI))
        self.last_enc_s = now
        self.stats.replies += 1

    def _iq(self) -> None:
        if "drive_silent" in self._faults:
            return
        cur = self._snap[1] * self.direction
        self._out("Get_Iq", (cur, cur))

    # --- the physics thread's cyclic messages -------------------------------------------------
    def _physics_tick(self, now: float, wall_ticks: int) -> None:
        with_host = self._last_rx_s > 0.0
        if with_host and self.axis_state == CLOSED_LOOP and now - self._last_rx_s > self.odrive_watchdog_s:
            self.watchdog_tripped_s = now
            self._error(WATCHDOG_TIMER_EXPIRED)
        self._cmd = self._torque()
        super()._physics_tick(now, wall_ticks)
        if now >= self._hb_due:
            self._hb_due = now + self.heartbeat_s
            if "heartbeat_stop" in self._faults:
                self._effect("heartbeat_stop")
            else:
                self._out("Heartbeat", (self.axis_error, self.axis_state, 0, 0))
                self.last_hb_sent_s = now
        if now >= self._enc_due:
            self._enc_due = now + self.encoder_s
            self._estimates(now)
            self._iq()
        self._send_load_cell(now)

    def _send_load_cell(self, now: float) -> None:
        if "sensors_silent" in self._faults:
            self._effect("sensors_silent")
            return
        force = float(self._snap[2])
        spike = self._faults.get("force_spike")
        if spike is not None:
            if now < self._spike_until:
                force += float(spike["spike_n"])
                self._effect("force_spike")
            else:
                self._faults.pop("force_spike", None)
        if not math.isfinite(force):
            force = 0.0
        force = max(-2.1e7, min(2.1e7, force))
        try:
            data = self.amp.encode(force)
            self.bus.send(self._message(arbitration_id=self.amp.frame_id, data=data, is_extended_id=False))
        except Exception:
            self.stats.send_errors += 1
