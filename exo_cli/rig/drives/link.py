"""The receiving half every CAN drive link shares: a receive thread for the set-up and the stop,
the control loop's own drain during the trial (``exo_cli.rig.handover``), as
:class:`exo_cli.rig.drive.DriveLink` does for exo-rig-v1 (whose code stays as it was)."""

from __future__ import annotations

import contextlib
import threading
import time
from abc import abstractmethod
from typing import Any

from exo_cli.plant.base import FLAG_FAULT
from exo_cli.rig.drive import MAX_STAMP_CORRECTION_S
from exo_cli.rig.drives.base import DriveBackend
from exo_cli.rig.handover import Handover


class PolledLink(DriveBackend):
    """Receive thread + polled drain + send bookkeeping; subclasses decode in :meth:`_handle`."""

    def __init__(self, bus: Any, name: str) -> None:
        import can

        self._message = can.Message
        self.bus = bus
        self.status = None
        self.sensors = None
        self.counter = 255
        self.sent = 0
        self.send_errors = 0
        self.last_send_error = None
        self.last_send_s = 0.0
        self.send_times = [0.0] * 256
        self.received: dict[str, int] = {"status": 0, "sensors": 0, "bad": 0, "other": 0}
        self._send_lock = threading.Lock()
        self._reply_done = False
        self._faults: list[str] = []  #: latched, in the order they came; never cleared within a trial
        self._fault_flag = 0
        self._stop = threading.Event()
        self._handover = Handover()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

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
                self._arrive(msg)

    def _arrive(self, msg: Any) -> None:
        arrival = time.perf_counter()
        waited = time.time() - msg.timestamp
        if 0.0 < waited <= MAX_STAMP_CORRECTION_S:  # dated back to its bus time stamp (DriveLink)
            arrival -= waited
        if msg.is_error_frame or msg.is_remote_frame:
            self.received["other"] += 1
            return
        try:
            self._handle(msg, arrival)
        except Exception:  # a short or malformed frame: counted, never fatal to the thread
            self.received["bad"] += 1

    @abstractmethod
    def _handle(self, msg: Any, arrival: float) -> None:
        """Decode one frame received at ``arrival`` (perf_counter s)."""

    def _latch(self, what: str) -> None:
        """Latch a fault (once per text): the link reports FLAG_FAULT until the next start-up."""
        if what not in self._faults:
            self._faults.append(what)
        self._fault_flag = FLAG_FAULT

    def fault_detail(self) -> str:
        return "; ".join(self._faults)

    def take_over(self, timeout_s: float = 0.1) -> bool:
        return self._handover.take_over(timeout_s)

    def hand_back(self) -> None:
        self._handover.hand_back()

    def poll(self) -> int:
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
            self._arrive(msg)
            n += 1
            if self._reply_done:
                break
        return n

    @property
    def reply_in(self) -> bool:
        return self._reply_done

    def _send(self, arbitration_id: int, data: bytes | bytearray, remote: bool = False) -> bool:
        try:
            self.bus.send(
                self._message(arbitration_id=arbitration_id, data=data, is_extended_id=False, is_remote_frame=remote)
            )
        except Exception as err:
            self.send_errors += 1
            self.last_send_error = f"{type(err).__name__}: {err}"
            return False
        return True

    def _spend_counter(self) -> tuple[int, float]:
        """The next counter, spent now (before the frame leaves, as DriveLink.send)."""
        counter = (self.counter + 1) & 0xFF
        now = time.perf_counter()
        self.counter = counter
        self.last_send_s = now
        self.send_times[counter] = now
        return counter, now

    def _close_thread(self) -> None:
        self._stop.set()
        self._handover.hand_back()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)

    def _shutdown_bus(self) -> None:
        with contextlib.suppress(Exception):
            self.bus.shutdown()


class CanLoadCell:
    """``[load_cell] source = "can"``: a separate amplifier's frame on the drive's bus, described
    in a DBC file (design/drives.md): force = newton_per_unit x (signal - zero), the signal scaled
    as the DBC says. The frame's identifier and layout come from the DBC (cantools), decoded with
    the struct fast path where the layout allows (exo_cli.rig.dbc.codec_for)."""

    def __init__(self, cfg: Any, folder: Any, source: str) -> None:
        import cantools

        from exo_cli.rig.dbc import codec_for
        from exo_cli.rig.drives.config import resolve

        path = resolve(cfg.dbc, folder)
        db: Any = cantools.database.load_file(str(path), database_format="dbc", strict=True)
        msg = db.get_message_by_name(cfg.message)
        self.path = str(path)
        self.frame_id: int = msg.frame_id
        self.codec = codec_for(msg)
        self._at = self.codec.names.index(cfg.signal)
        self._scale, self._zero = float(cfg.newton_per_unit), float(cfg.zero)
        #: (arrival_s, force_n) of the latest frame
        self.latest: tuple[float, float] | None = None
        self.frames = 0

    def handle(self, data: bytes | bytearray, arrival: float) -> None:
        raw = float(self.codec.decode(data)[self._at])
        self.latest = (arrival, self._scale * (raw - self._zero))
        self.frames += 1
