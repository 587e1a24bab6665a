"""The CAN link to the motor drive (``design/rig-interface.md``, "CAN bus").

:class:`DriveLink` opens a python-can bus from the rig file's ``[can]`` table (any python-can
interface: socketcan, pcan, kvaser, slcan, virtual, udp_multicast, ...), receives
``DriveStatus`` (0x281) and ``DriveSensors`` (0x282) in its own thread, or, once the control
loop has taken over (:meth:`DriveLink.take_over`), whenever the loop calls
:meth:`DriveLink.poll` at the start of a tick, and keeps the latest of each with its arrival
time (``time.perf_counter``). :meth:`DriveLink.send` encodes one ``DriveCommand`` (0x200)
with the layout derived from the DBC file (``exo_cli.rig.dbc.FrameCodec``; frames are decoded
the same way) and sends it at once, stepping the command counter (+1 mod 256,
rig-interface.md byte 7).

A plain receive thread rather than ``can.Notifier``: a Notifier stops delivering after the first
exception in a listener unless ``on_error`` is overridden (``design/engineering-notes.md``);
here a bad frame is counted and the thread goes on.
"""

from __future__ import annotations

import contextlib
import threading
import time
from typing import Any

from exo_cli.errors import ConfigError, ExoError
from exo_cli.rig.config import CanConfig
from exo_cli.rig.dbc import RigDatabase, codec_for, load_database
from exo_cli.rig.handover import Handover

MODE_DISABLED = 0  #: rig-interface.md 0x200 byte 6: 0 disabled (no torque)
#: python-can stamps a received frame on the time.time() clock (socketcan: the kernel's
#: reception time; virtual, udp_multicast: the sender's); a frame read this much later than
#: its stamp at most is dated back by the difference, so that a receive thread that waited for
#: the interpreter lock does not make an old frame look fresh (the age would be underestimated)
MAX_STAMP_CORRECTION_S = 0.05


def open_bus(can_cfg: CanConfig, *, source: str, receive_own_messages: bool = False) -> Any:
    """``can.Bus(interface=..., channel=..., bitrate=...)`` from ``[can]``; one sentence naming
    the rig file for any problem (an unknown interface name is a configuration error)."""
    import can

    if can_cfg.interface not in can.interfaces.VALID_INTERFACES:
        known = ", ".join(sorted(can.interfaces.VALID_INTERFACES))
        raise ConfigError(
            f'{source}: can.interface "{can_cfg.interface}" is not a python-can interface (known: {known}).'
        )
    kwargs: dict[str, Any] = {}
    if receive_own_messages:
        kwargs["receive_own_messages"] = True
    try:
        return can.Bus(interface=can_cfg.interface, channel=can_cfg.channel, bitrate=can_cfg.bitrate, **kwargs)
    except (can.CanError, OSError, ValueError, ImportError, TypeError) as err:
        raise ExoError(
            f"{source}: cannot open the CAN bus {can_cfg.interface} channel {can_cfg.channel} ({err})."
        ) from None


def natively_filtered(bus: Any) -> bool:
    """Whether ``bus`` filters received frames itself (its class overrides python-can's
    ``BusABC._apply_filters``) rather than in ``BusABC.recv``."""
    import can

    impl = getattr(type(bus), "_apply_filters", None)
    return impl is not None and impl is not can.BusABC._apply_filters


class DriveLink:
    """The host's side of the CAN bus: latest drive frames in, commands out."""

    def __init__(self, bus: Any, *, db: RigDatabase | None = None, name: str = "can-rx") -> None:
        import can

        self._message = can.Message
        self.bus = bus
        self.db = db or load_database()
        self.command_id: int = self.db.command.frame_id
        self.status_id: int = self.db.status.frame_id
        self.sensors_id: int = self.db.sensors.frame_id
        #: (arrival_s, velocity_rad_s, current_a, flags, counter_echo) of the latest DriveStatus
        self.status: tuple[float, float, float, int, int] | None = None
        #: (arrival_s, cable_force_n, position_rad) of the latest DriveSensors
        self.sensors: tuple[float, float, float] | None = None
        #: the counter of the last DriveCommand sent (rig-interface.md byte 7)
        self.counter = 255
        self.sent = 0
        self.send_errors = 0
        self.last_send_error: str | None = None
        self.last_send_s = 0.0
        #: perf_counter time each counter value was last sent (for the in-flight allowance)
        self.send_times = [0.0] * 256
        self.received = {"status": 0, "sensors": 0, "bad": 0, "other": 0}
        self._send_lock = threading.Lock()
        # the frame layouts, derived from the DBC once (exo_cli.rig.dbc.FrameCodec: struct, not
        # cantools, in the tick); values travel in each codec's signal order
        cmd, status, sensors = codec_for(self.db.command), codec_for(self.db.status), codec_for(self.db.sensors)
        self.codecs = {"command": cmd, "status": status, "sensors": sensors}
        try:
            self._cmd_at = [cmd.names.index(n) for n in ("velocity_ref", "current_ref", "mode", "counter")]
            self._st_at = [status.names.index(n) for n in ("velocity", "current", "flags", "counter_echo")]
            self._se_at = [sensors.names.index(n) for n in ("cable_force", "position")]
        except ValueError as err:
            raise ConfigError(f"{self.db.path}: a signal of design/rig-interface.md is missing ({err}).") from None
        self._values: list[float | int] = [0] * len(cmd.names)  # reused by send()
        #: the reply to the last command sent: its DriveStatus (counter_echo the last counter,
        #: arrived after the send) has been received, and a DriveSensors after it (poll stops there)
        self._reply_status = False
        self._reply_done = False
        self._encode = cmd.encode
        self._dec_status, self._dec_sensors = status.decode, sensors.decode
        self._stop = threading.Event()
        self._handover = Handover()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        # filters only where the interface applies them itself (a kernel or an adapter):
        # python-can's software fallback (udp_multicast, virtual, ...) makes recv(0) return None
        # at the first frame it rejects, which ended the tick's drain at our own echoed command
        # with the drive's reply still waiting (read a tick late). _handle filters by identifier.
        if natively_filtered(bus):
            with contextlib.suppress(Exception):
                bus.set_filters(
                    [
                        {"can_id": self.status_id, "can_mask": 0x7FF, "extended": False},
                        {"can_id": self.sensors_id, "can_mask": 0x7FF, "extended": False},
                    ]
                )

    def start(self) -> None:
        self._thread.start()

    # --- host -> drive ----------------------------------------------------------------------
    def send(self, mode: int, velocity_ref_rad_s: float, current_ref_a: float) -> int:
        """Encode and send one DriveCommand now; return its counter (-1 if the send failed).
        The caller bounds the values (the DBC range check, as cantools' strict one, is the last line)."""
        with self._send_lock:
            counter = (self.counter + 1) & 0xFF
            f, at = self._values, self._cmd_at
            f[at[0]] = velocity_ref_rad_s
            f[at[1]] = current_ref_a
            f[at[2]] = mode
            f[at[3]] = counter
            try:
                data = self._encode(*f)
            except Exception as err:  # out of the DBC ranges: nothing is sent
                self.send_errors += 1
                self.last_send_error = f"{type(err).__name__}: {err}"
                return -1
            # the counter is spent before the frame leaves: the reply can be read by the receive
            # thread before bus.send returns here, and must never echo a counter "not yet sent".
            # A frame that then fails to go out counts as a lost command (counter_echo lags).
            now = time.perf_counter()
            self.counter = counter
            self.last_send_s = now
            self.send_times[counter] = now
            self._reply_status = False
            self._reply_done = False  # reply_in: not until a poll has received this one's reply
            try:
                self.bus.send(self._message(arbitration_id=self.command_id, data=data, is_extended_id=False))
            except Exception as err:  # the drive's watchdog disables it if this persists
                self.send_errors += 1
                self.last_send_error = f"{type(err).__name__}: {err}"
                return -1
            self.sent += 1
            return counter

    def counter_lag(self, echo: int, at_s: float, inflight_s: float) -> int:
        """Commands sent at least ``inflight_s`` before ``at_s`` (when the DriveStatus carrying
        ``echo`` arrived) that ``echo`` (its ``counter_echo``) does not cover: rig-interface.md's
        "lags the last sent counter", less the commands the drive could not have applied yet."""
        c = self.counter
        times = self.send_times
        cutoff = at_s - inflight_s
        steps = 0
        while c != echo and times[c] > cutoff and steps < 255:
            c = (c - 1) & 0xFF
            steps += 1
        return (c - echo) & 0xFF

    def send_disable(self) -> int:
        """Mode 0 now (rig-interface.md: 0 = disabled, no torque)."""
        return self.send(MODE_DISABLED, 0.0, 0.0)

    # --- drive -> host ----------------------------------------------------------------------
    # the receive side runs in a thread until the control loop takes it over (take_over): the
    # loop then drains the bus itself at the start of every tick (poll), so that no other thread
    # of this process wakes up, and takes the interpreter lock, between two ticks
    def _run(self) -> None:
        bus = self.bus
        while not self._stop.is_set():
            if not self._handover.thread_may_receive():
                continue
            try:
                msg = bus.recv(0.002)
            except Exception:
                self.received["bad"] += 1
                if self._stop.wait(0.01):
                    break
                continue
            if msg is not None:
                self._handle(msg)

    def take_over(self, timeout_s: float = 0.1) -> bool:
        """From now on the caller receives, with :meth:`poll`; the thread stands by. True once
        the thread is out of its last ``recv``."""
        return self._handover.take_over(timeout_s)

    def hand_back(self) -> None:
        """The thread receives again."""
        self._handover.hand_back()

    def poll(self) -> int:
        """Handle the frames waiting on the bus now (never blocks); how many there were.

        It stops early once the reply to the last command sent is in (its DriveStatus, echoing
        that command's counter and arrived after it was sent, then a DriveSensors): nothing newer
        can be waiting (rig-interface.md: one DriveStatus per received command, DriveSensors right
        after it), and the receive that would find the bus empty is the tick's costliest
        (``benchmarks/profile_tick.py``). Anything else waiting (an older backlog, frames of other
        identifiers) is drained to the end as before."""
        bus = self.bus
        self._reply_done = False
        n = 0
        while n < 64:
            try:
                msg = bus.recv(0.0)
            except Exception:
                self.received["bad"] += 1
                break
            if msg is None:
                break
            self._handle(msg)
            n += 1
            if self._reply_done:
                break
        return n

    @property
    def reply_in(self) -> bool:
        """Whether the last :meth:`poll` received the whole reply to the last command sent (its
        DriveStatus echoing that counter and arrived after the send, then a DriveSensors)."""
        return self._reply_done

    def _handle(self, msg: Any) -> None:
        arrival = time.perf_counter()
        waited = time.time() - msg.timestamp
        if 0.0 < waited <= MAX_STAMP_CORRECTION_S:  # older stamps, or none: an interface with its own clock
            arrival -= waited
        received = self.received
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            received["other"] += 1
            return
        aid = msg.arbitration_id
        try:
            if aid == self.status_id:
                d = self._dec_status(msg.data)
                at = self._st_at
                echo = int(d[at[3]])
                self.status = (arrival, float(d[at[0]]), float(d[at[1]]), int(d[at[2]]), echo)
                received["status"] += 1
                c = self.counter
                self._reply_status = echo == c and arrival >= self.send_times[c]
            elif aid == self.sensors_id:
                d = self._dec_sensors(msg.data)
                at = self._se_at
                self.sensors = (arrival, float(d[at[0]]), float(d[at[1]]))
                received["sensors"] += 1
                if self._reply_status:
                    self._reply_done = True
            else:
                received["other"] += 1  # our own commands echoed back (udp_multicast), others
        except Exception:  # a short or malformed frame: counted, never fatal to the thread
            received["bad"] += 1

    def close(self) -> None:
        self._stop.set()
        self._handover.hand_back()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)
        with contextlib.suppress(Exception):
            self.bus.shutdown()

    def stats(self) -> dict[str, int]:
        return {"sent": self.sent, "send_errors": self.send_errors, **self.received}
