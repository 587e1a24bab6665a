"""The real rig behind the :class:`~exo_cli.plant.base.Plant` interface (a batch of one).

The motor drive over CAN (:mod:`exo_cli.rig.drive`), the trunk IMU over a serial line
(:mod:`exo_cli.rig.imu`), the load cell from ``DriveSensors.cable_force``; everything as
``design/rig-interface.md`` fixes it. The control loop, the controller, the supervisor and the
trial writer are the same as for the simulated plant.

Safety, in the order things happen:

* :meth:`RigPlant.open` opens the bus and the port and starts a keep-alive thread that sends
  mode 0 every millisecond: the drive answers (it must, within ``startup_timeout_s``), its
  command watchdog is re-armed by the mode-0 frames (rig-interface.md: "stays disabled until it
  has received a command with mode 0 followed by one with mode 1 or 2"), and it stays fed while
  the trial files are created. The first :meth:`command` of the loop takes over; the first mode
  1 or 2 it sends is the enable.
* :meth:`command` bounds every reference (``limits.max_motor_velocity_rad_s``,
  ``limits.max_motor_current_a``) and sends at once; a non-finite value or an unknown mode
  sends mode 0 and latches the stop (the supervisor then sees a drive commanded on but
  reporting off, and stops the trial within its drive timeout).
* :meth:`safe_stop` sends mode 0 at once from the caller's thread, latches, and restarts the
  keep-alive so mode 0 keeps flowing after the loop has ended; :meth:`close` keeps sending it
  for at least 100 ms (rig-interface.md, "A safety stop sends mode 0 at once, keeps sending it
  for at least 100 ms") before it releases the bus and the port.

Receiving: the CAN bus and the IMU port have receive threads for the set-up and the stop. From
the first tick on, the loop's thread drains both itself (``DriveLink.poll``, ``ImuReader.poll``,
never blocking) and the threads stand by, so that no other thread of this process takes the
interpreter lock between two ticks (measured with ``benchmarks/bench_rig_loop.py``: the
receive threads alone raised an empty tick's p99 lateness from about 0.1 to 0.4 ms on the
2-core VM; receive threads at SCHED_FIFO 79, in ten runs alternated with the polled loop,
took the tick's compute median from 67-99 to 48-72 us but not its p99, 114-330 against 143-252
us, and made no fewer late ticks). It drains them in
:meth:`prefetch`, which the real-time clock calls as it wakes, in the slack before its spin
(``exo_cli.run.clock``): the drive's reply to the last command (DriveStatus, then DriveSensors)
has arrived long before, so :meth:`read` at the deadline only copies the latest values into the
row, and drains the bus once more only when that reply was still missing. An IMU frame that
arrives in the spin (0.3 ms of the 2 ms between frames at 500 Hz) is read at the next tick, one
tick older, and dated at the prefetch that read it (its age overestimated, never under). What
this saves the tick: the system calls after the wake-up, the costliest part of it
(``benchmarks/profile_tick.py``). The per-tick methods allocate nothing but the CAN frame and
import nothing.
"""

from __future__ import annotations

import atexit
import contextlib
import math
import sys
import threading
import time
from typing import Any

import numpy as np

from exo_cli.config import to_dict
from exo_cli.errors import ExoError
from exo_cli.plant.base import (
    C_CURRENT_REF,
    C_MODE,
    C_VELOCITY_REF,
    FLAG_ENABLED,
    FLAG_FAULT,
    FLAG_OVERCURRENT,
    FLAG_OVERTEMP,
    MODE_CURRENT,
    MODE_DISABLED,
    MODE_VELOCITY,
    S_COUNTER_LAG,
    S_DRIVE_AGE,
    S_DRIVE_FLAGS,
    S_FORCE,
    S_IMU_AGE,
    S_MOTOR_CURRENT,
    S_MOTOR_POSITION,
    S_MOTOR_VELOCITY,
    S_TIME,
    S_TRUNK_ACCELERATION,
    S_TRUNK_ANGLE,
    S_TRUNK_VELOCITY,
    Plant,
)
from exo_cli.protocol.schema import SafetyConfig, TimingConfig
from exo_cli.rig.config import RigFile, merged_safety
from exo_cli.rig.daq import DaqLoadCell
from exo_cli.rig.dbc import load_database
from exo_cli.rig.drive import open_bus
from exo_cli.rig.drives import open_drive
from exo_cli.rig.drives.base import DriveBackend
from exo_cli.rig.imu import ImuReader, open_serial

STOP_HOLD_S = 0.100  #: rig-interface.md: keep sending mode 0 for at least 100 ms
KEEPALIVE_PERIOD_S = 0.001  #: mode 0 as often as the loop would send commands (1 kHz)
IMU_FRAMES_AT_START = 3  #: valid frames the IMU must deliver before a trial starts
FAULT_FLAGS = FLAG_FAULT | FLAG_OVERCURRENT | FLAG_OVERTEMP
#: the interpreter's thread switch interval while the rig is open. CPython's default (5 ms)
#: lets a thread that never blocks keep the lock for 5 ms while the CAN and IMU receive threads
#: wait: after any stall the loop runs its missed ticks back to back, the replies to those
#: commands sit unread, and the counter_echo lag looks like lost commands. 0.5 ms is longer
#: than the loop's 0.3 ms final spin, so it does not cut into the spin.
SWITCH_INTERVAL_S = 0.0005
#: the loop drains the CAN bus and the IMU port at the start of each tick instead of leaving
#: them to receive threads (measured: the threads alone took an empty 1 kHz tick's p99 lateness
#: from about 0.1 ms to 0.4 ms on the 2-core VM, benchmarks/bench_rig_loop.py)
POLLED_IO = True
#: counter_echo lag: the commands sent at least this long before a DriveStatus arrived that its
#: counter_echo does not cover (round trip p99 about 0.3 ms on a quiet machine,
#: engineering-notes.md; a drive working through a backlog, or an emulator waiting for the
#: interpreter lock, a few ms). A frozen echo is still seen within max_counter_lag ticks plus
#: this.
INFLIGHT_S = 0.003
#: the keep-alive thread's longest sleep while there is nothing to do (the loop runs; a stop or
#: close wakes it at once): each wake-up takes the interpreter lock, which the
#: SCHED_FIFO loop may then have to wait for (exo_cli.rig.handover.STANDBY_S)
IDLE_WAIT_S = 1.0


class RigPlant(Plant):
    """The rig: one drive, one IMU, one load cell (``design/rig-interface.md``)."""

    kind = "rig"
    batch = 1

    def __init__(
        self,
        rig: RigFile,
        protocol_safety: SafetyConfig,
        timing: TimingConfig,
        *,
        bus: Any = None,
        serial_port: Any = None,
        reset_drive_fault: bool = False,
    ) -> None:
        self.rig = rig
        #: the operator confirmed that a drive found in fault at start-up may be reset (CiA 402)
        self.reset_drive_fault = reset_drive_fault
        self.subject_id = ""
        self.source = str(rig.path)
        self.limits = rig.config.limits
        #: what the supervisor enforces on this rig: the stricter of protocol and rig file
        self.safety = merged_safety(protocol_safety, self.limits, source=self.source)
        self.timing = timing
        self.rate_hz = timing.rate_hz
        self._bus_given = bus
        self._serial_given = serial_port
        self.link: DriveBackend | None = None
        self.imu: ImuReader | None = None
        #: the load cell on an NI DAQ ([load_cell] source = "nidaqmx"); None: the drive's ADC
        self.daq: DaqLoadCell | None = None
        self._vmax = float(self.limits.max_motor_velocity_rad_s)
        self._imax = float(self.limits.max_motor_current_a)
        #: rig-interface.md Directions: +1 the drive's positive winds cable in; -1 (``[drive]
        #: direction``) the host negates velocity and current both ways, and the position, at the
        #: wire: the controller and the supervisor always see the contract's convention
        self.direction = float(rig.config.drive.direction)
        #: the loop thread's scheduling (``[realtime]``), applied by the control loop
        self.realtime = rig.config.realtime
        self._t0 = time.perf_counter()
        self._opened = False
        self._closed = False
        self._stopped = False  #: latched by safe_stop / a bad command: mode 0 from then on
        self.stop_cause: str | None = None
        self._stop_s: float | None = None
        self.bad_commands = 0
        self._keepalive_on = threading.Event()
        self._closing = threading.Event()
        self._keepalive = threading.Thread(target=self._keepalive_run, name="rig-keepalive", daemon=True)
        self._polling = False  #: the loop receives (DriveLink.poll, ImuReader.poll), not the threads
        self._prefetched = False  #: prefetch has drained both since the last read
        self._loop_started = False
        self._switch_interval: float | None = None
        self._auto_close: threading.Timer | None = None
        self._close_lock = threading.Lock()
        self._close_done = threading.Event()

    # --- set-up ------------------------------------------------------------------------------
    def open(self) -> None:
        """Open the bus and the IMU port, start the receive threads and the keep-alive, and
        check that the drive answers and the IMU streams (one sentence naming what failed)."""
        if self._opened:
            return
        cfg = self.rig.config
        if cfg.drive.protocol == "exo-rig-v1":
            load_database()  # parse the DBC file now, not in the first tick
        bus = self._bus_given if self._bus_given is not None else open_bus(cfg.can, source=self.source)
        self.link = open_drive(self.rig, bus, reset_fault=self.reset_drive_fault)
        self.link.start()
        try:
            ser = self._serial_given
            if ser is None:
                try:
                    ser = open_serial(cfg.imu.port, cfg.imu.baudrate)
                except Exception as err:
                    raise ExoError(f"{self.source}: cannot open the IMU port {cfg.imu.port} ({err}).") from None
            self.imu = ImuReader(ser)
            self.imu.start()
            if cfg.load_cell.source == "nidaqmx":
                self.daq = DaqLoadCell(cfg.load_cell, source=self.source)
                self.daq.open()
            self._switch_interval = sys.getswitchinterval()
            sys.setswitchinterval(min(self._switch_interval, SWITCH_INTERVAL_S))
            self._opened = True
            atexit.register(self.close)
            self._t0 = time.perf_counter()
            self._keepalive_on.set()
            self._keepalive.start()
            self._check_startup(self.limits.startup_timeout_s)
        except BaseException:
            self.close(hold_s=0.0 if not self._opened else STOP_HOLD_S)
            raise

    def _check_startup(self, timeout_s: float) -> None:
        """The drive answers the keep-alive's mode-0 frames, echoes their counter, reports
        neither a fault nor enabled; the IMU delivers valid frames."""
        link, imu = self.link, self.imu
        assert link is not None and imu is not None
        cfg = self.rig.config
        deadline = time.perf_counter() + timeout_s
        where = f"{cfg.can.interface} channel {cfg.can.channel}"
        # the drive's own start-up (design/drives.md): exo-rig-v1 answers and echoes the
        # keep-alive's mode 0; CiA 402 walks NMT, the PDO set-up and its state machine
        link.bring_up(timeout_s, where, self.source, self.safety.max_counter_lag)
        deadline = max(deadline, time.perf_counter() + 0.05)
        while imu.parser.frames < IMU_FRAMES_AT_START and time.perf_counter() < deadline:
            time.sleep(0.002)
        if imu.parser.frames < IMU_FRAMES_AT_START:
            p = imu.parser
            why = []
            if p.garbage_bytes:
                why.append(f"{p.garbage_bytes} bytes of garbage")
            if p.bad_crc:
                why.append(f"{p.bad_crc} frames with a bad CRC")
            if p.duplicates:
                why.append(f"{p.duplicates} repeated frames")
            if imu.error:
                why.append(f"read error {imu.error}")
            detail = f" ({', '.join(why)}: check imu.baudrate and the wiring)" if why else ""
            raise ExoError(
                f"{self.source}: the IMU sent no valid frames on {cfg.imu.port} within {timeout_s:g} s{detail}."
            )

    def start(self) -> None:
        """Called by the loop just before its first tick: a DriveStatus, a DriveSensors and an
        IMU frame must arrive after this call (the set-up before it may have held the
        interpreter for a while; the keep-alive has kept feeding the drive mode 0 since), and
        the drive must report neither a fault nor enabled."""
        self.open()
        link, imu = self.link, self.imu
        assert link is not None and imu is not None
        if self._stopped:
            raise ExoError(f"{self.source}: the rig was stopped before the trial started ({self.stop_cause}).")
        t_call = time.perf_counter()
        deadline = t_call + self.limits.startup_timeout_s
        while True:
            st, se, im = link.status, link.sensors, imu.parser.latest
            lc = self.daq.latest if self.daq is not None else None
            drive_ok = st is not None and se is not None and min(st[0], se[0]) > t_call
            imu_ok = im is not None and im[0] > t_call
            daq_ok = self.daq is None or (lc is not None and lc[0] > t_call)
            if drive_ok and imu_ok and daq_ok:
                break
            if time.perf_counter() > deadline:
                what = (
                    "the drive stopped answering"
                    if not drive_ok
                    else "the IMU stopped streaming"
                    if not imu_ok
                    else "the load cell's DAQ delivers no samples"
                )
                raise ExoError(f"{self.source}: {what} before the trial started.")
            time.sleep(0.0005)
        assert st is not None
        if st[3] & (FAULT_FLAGS | FLAG_ENABLED):
            detail = link.fault_detail()
            raise ExoError(
                f"{self.source}: the drive reports flags 0x{st[3]:02x} while commanded mode 0 "
                f"just before the trial{f' ({detail})' if detail else ''}; not starting."
            )
        link.arm(self.source)  # CiA 402: the drive now watches the host's heartbeat (1016h)
        # from the first tick on, the loop drains the bus and the IMU port itself (read): no
        # receive thread then takes the interpreter lock between ticks
        if POLLED_IO:
            self._polling = link.take_over() and imu.take_over()
            if not self._polling:
                self._hand_back()
        self._t0 = time.perf_counter()

    def _hand_back(self) -> None:
        """The receive threads take over again (the loop has ended)."""
        if self._polling:
            self._polling = False
            if self.link is not None:
                self.link.hand_back()
            if self.imu is not None:
                self.imu.hand_back()

    def safety_limits(self, safety: SafetyConfig) -> SafetyConfig:
        """The limits the supervisor enforces: the protocol's made stricter by ``[limits]``."""
        self.safety = merged_safety(safety, self.limits, source=self.source)
        return self.safety

    # --- the tick ----------------------------------------------------------------------------
    def prefetch(self) -> None:
        """Drain the CAN bus and the IMU port (never blocks), before the tick's deadline."""
        if self._polling:
            link, imu = self.link, self.imu
            if link is not None and imu is not None:
                link.poll()
                imu.poll()
                self._prefetched = True

    def read(self, sensors: np.ndarray) -> None:
        link, imu = self.link, self.imu
        if link is None or imu is None:
            raise ExoError(f"{self.source}: the rig is not open.")
        if self._polling:
            if not self._prefetched:  # a caller that did not prefetch: drain both here
                self.prefetch()
            elif not link.reply_in:
                link.poll()  # the reply to the last command was not in at the prefetch: look again
            self._prefetched = False
        now = time.perf_counter()
        st = link.status
        se = link.sensors
        im = imu.parser.latest
        row = sensors[0]
        row[S_TIME] = now - self._t0
        if im is not None:
            row[S_TRUNK_ANGLE] = im[1]
            row[S_TRUNK_VELOCITY] = im[2]
            row[S_TRUNK_ACCELERATION] = im[3]
            row[S_IMU_AGE] = now - im[0]
        else:
            row[S_IMU_AGE] = now - self._t0 + 1e3
        if st is not None and se is not None:
            d = self.direction
            row[S_MOTOR_VELOCITY] = st[1] * d
            row[S_MOTOR_CURRENT] = st[2] * d
            row[S_DRIVE_FLAGS] = st[3] | link.watch(now)
            # against the commands sent before this DriveStatus arrived (by its bus time stamp):
            # a receive thread that fell behind after a stall does not look like lost commands
            row[S_COUNTER_LAG] = link.counter_lag(st[4], st[0], INFLIGHT_S)
            row[S_FORCE] = se[1]  # positive in tension whatever the direction
            row[S_MOTOR_POSITION] = se[2] * d
            # the older of the pair: the load cell is as vital as the status
            row[S_DRIVE_AGE] = now - (st[0] if st[0] < se[0] else se[0])
        else:
            row[S_DRIVE_AGE] = now - self._t0 + 1e3
        daq = self.daq
        if daq is not None:  # the load cell on a DAQ: its force, and its age counts as the drive's
            lc = daq.latest
            if lc is None:
                row[S_FORCE] = math.nan
                row[S_DRIVE_AGE] = now - self._t0 + 1e3
            else:
                row[S_FORCE] = lc[1]
                if now - lc[0] > row[S_DRIVE_AGE]:
                    row[S_DRIVE_AGE] = now - lc[0]

    def command(self, commands: np.ndarray) -> None:
        link = self.link
        if link is None:
            raise ExoError(f"{self.source}: the rig is not open.")
        if not self._loop_started:
            self._loop_started = True
            self._keepalive_on.clear()  # the loop feeds the drive from now on
        if self._stopped:
            link.send_stop()
            return
        mode = commands.item(0, C_MODE)
        vel = commands.item(0, C_VELOCITY_REF)
        cur = commands.item(0, C_CURRENT_REF)
        d = self.direction  # the bounds are symmetric: bound, then turn into the drive's direction
        if mode == MODE_VELOCITY and math.isfinite(vel):
            vmax = self._vmax
            link.send(MODE_VELOCITY, d * (vmax if vel > vmax else (-vmax if vel < -vmax else vel)), 0.0)
        elif mode == MODE_CURRENT and math.isfinite(cur):
            imax = self._imax
            link.send(MODE_CURRENT, 0.0, d * (imax if cur > imax else (-imax if cur < -imax else cur)))
        elif mode == MODE_DISABLED:
            link.send(MODE_DISABLED, 0.0, 0.0)
        else:
            self.bad_commands += 1
            self._latch(f"invalid command (mode {mode}, velocity_ref {vel}, current_ref {cur})")
            link.send_stop()

    # --- stopping ----------------------------------------------------------------------------
    def _latch(self, cause: str) -> None:
        if not self._stopped:
            self._stopped = True
            self.stop_cause = cause
            self._stop_s = time.perf_counter()
        self._keepalive_on.set()

    def safe_stop(self, b: int | None = None) -> None:
        """Mode 0 now, from the caller's thread; mode 0 from then on, fed by the keep-alive
        once the loop stops sending. ``b=None`` (the loop's last call, once the run is over)
        also closes the plant after 100 ms of mode 0. Never raises."""
        try:
            self._latch("safe stop")
            if self.link is not None and not self._closed:
                self.link.send_stop()
        except Exception as err:  # the keep-alive retries; the drive's watchdog is the backstop
            sys.stderr.write(f"rig: sending mode 0 failed ({err})\n")
        if b is None:
            self._hand_back()
        if b is None and self._opened and not self._closed and self._auto_close is None:
            self._auto_close = threading.Timer(STOP_HOLD_S, self.close)
            self._auto_close.daemon = True
            self._auto_close.start()

    def _keepalive_run(self) -> None:
        """Mode 0 every KEEPALIVE_PERIOD_S whenever nobody else has sent a command for that
        long, while switched on (before the loop's first command, after a stop)."""
        perf = time.perf_counter
        while not self._closing.is_set():
            if not self._keepalive_on.wait(IDLE_WAIT_S):
                continue
            link = self.link
            if link is None:
                time.sleep(KEEPALIVE_PERIOD_S)
                continue
            due = link.last_send_s + KEEPALIVE_PERIOD_S
            early = due - perf()
            if early <= 0.0001:
                if self._stopped:
                    link.send_stop()
                else:
                    link.send_disable()
            else:
                time.sleep(early - 0.0001)  # sleep overshoots by about 0.1 ms

    def close(self, hold_s: float = STOP_HOLD_S) -> None:
        """Mode 0 until ``hold_s`` (100 ms by default) have passed since the stop, then
        release the bus and the port. Idempotent (a second caller waits for the first to
        finish); also registered with ``atexit``."""
        with self._close_lock:
            if self._closed:
                self._close_done.wait(2.0 + hold_s)
                return
            self._closed = True
        try:
            self._close_now(hold_s)
        finally:
            self._close_done.set()

    def _close_now(self, hold_s: float) -> None:
        with contextlib.suppress(Exception):
            atexit.unregister(self.close)
        try:
            if self.link is not None and self._keepalive.is_alive():
                self._latch("closed")
                self.link.send_stop()
                stop_s = self._stop_s if self._stop_s is not None else time.perf_counter()
                remaining = stop_s + hold_s - time.perf_counter()
                if remaining > 0:
                    time.sleep(remaining)  # the keep-alive sends mode 0 meanwhile
        finally:
            self._closing.set()
            if self._keepalive.is_alive() and self._keepalive is not threading.current_thread():
                self._keepalive.join(timeout=1.0)
            if self.link is not None:
                try:
                    self.link.send_stop()
                finally:
                    self.link.close()
            if self.imu is not None:
                self.imu.close()
            if self.daq is not None:
                self.daq.close()
            if self._switch_interval is not None:
                sys.setswitchinterval(self._switch_interval)

    # --- records -----------------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """Link counters: frames sent and received, IMU CRC errors, lost and repeated frames."""
        out: dict[str, Any] = {"bad_commands": self.bad_commands}
        if self.link is not None:
            out["can"] = self.link.stats()
        if self.imu is not None:
            out["imu"] = {**self.imu.parser.stats(), "read_errors": self.imu.read_errors}
        if self.daq is not None:
            out["load_cell"] = self.daq.stats()
        return out

    def stop_detail(self, b: int = 0) -> str:
        """The drive protocol's own words for the fault it reported (an EMCY decoded per CiA 301,
        an ODrive axis error), for the stop's reason; '' when it has none."""
        return self.link.fault_detail() if self.link is not None else ""

    def file_attrs(self) -> dict[str, Any]:
        """``drive_protocol`` and ``drive_identity`` (JSON: CiA 402 1018h vendor id, product code,
        revision, serial; the ODrive's serial and firmware) as root attributes of the trial file."""
        import json

        ident = self.link.identity() if self.link is not None else {}
        return {"drive_protocol": self.rig.config.drive.protocol, "drive_identity": json.dumps(ident, sort_keys=True)}

    def describe(self) -> dict[str, Any]:
        protocol = self.rig.config.drive.protocol
        out: dict[str, Any] = {
            "kind": "rig",
            "interface": "design/rig-interface.md version 1"
            if protocol == "exo-rig-v1"
            else f"design/drives.md {protocol} (the plant interface of design/rig-interface.md)",
            "drive_protocol": protocol,
            "drive": self.link.identity() if self.link is not None else {"protocol": protocol},
            "rig": self.rig.describe(),
            "safety_applied": to_dict(self.safety),
            "command_bounds": {"max_motor_velocity_rad_s": self._vmax, "max_motor_current_a": self._imax},
            "drive_direction": int(self.direction),
        }
        if protocol == "exo-rig-v1":
            db = load_database()
            out["dbc"] = {"file": db.path, "sha256": db.sha256}
        return out
