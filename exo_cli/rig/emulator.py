"""A rig emulator that speaks ``design/rig-interface.md`` exactly, with the simulated plant inside.

:class:`RigEmulator` is the drive and the IMU of a rig that does not exist yet: on any
python-can bus it answers every ``DriveCommand`` (0x200) with a ``DriveStatus`` (0x281) and a
``DriveSensors`` (0x282), and on a serial line (a pseudo-terminal it creates, or a port it is
given) it streams 22-byte IMU frames at the IMU rate. Behind both runs a
:class:`~exo_cli.plant.sim.plant.SimPlant` of one, advanced one control tick per millisecond
of the wall clock. It behaves like the drive the contract describes:

* the 20 ms command watchdog: no DriveCommand for 20 ms disables the motor and sets flag bit 4;
  the drive then stays disabled until a command with mode 0 followed by one with mode 1 or 2
  (it powers up in that state: nothing has been received yet);
* a fault (flag bit 1, 2 or 3) disables the motor until the fault is cleared and the same
  re-arm sequence follows;
* ``counter_echo`` is the counter of the last command applied;
* ``direction=-1`` emulates a rig wired the other way round (rig-interface.md, "Directions"):
  positive velocity and current pay cable out, so every command and the measured velocity,
  current and position change sign at its wire.

Fault switches (:data:`FAULTS`) inject what a real rig does wrong: the drive goes silent, the
load-cell frame stops, the IMU stops, freezes (repeats its last frame), sends garbage, bad
CRCs or a non-finite angle, the load cell spikes, the drive raises a fault flag or trips its
watchdog, or it keeps answering but ignores commands (``counter_echo`` frozen, or advancing
while the motor does not follow). Each switch records when it took effect
(``time.perf_counter``), so tests can time the host's reaction.

The subject follows the host's cues: until the host first enables the drive it stands upright
(the host tares then; a host whose set-up outlasts the lead-in gets a fresh standing subject
every half lead-in, so that it never starts bending unasked), and at that first enable, which
the protocol places at the end of the tare, the simulated plant becomes one that has stood
through exactly ``tare_s``, so the subject's protocol clock is the host's from then on, however
long the host took to start. After the host has been silent for ``idle_reset_s`` a fresh subject
waits for the next dry run.

Threads, not a busy loop: the physics thread sleeps to absolute deadlines and catches up when
late, and the receive thread blocks on the bus, so an emulator in the control loop's process
leaves it the interpreter lock (``design/engineering-notes.md``).
"""

from __future__ import annotations

import contextlib
import math
import os
import random
import threading
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from exo_cli.plant.base import (
    C_CURRENT_REF,
    C_MODE,
    C_VELOCITY_REF,
    FLAG_ENABLED,
    FLAG_FAULT,
    FLAG_WATCHDOG,
    S_DRIVE_FLAGS,
    S_FORCE,
    S_MOTOR_CURRENT,
    S_MOTOR_POSITION,
    S_MOTOR_VELOCITY,
    S_TIME,
    S_TRUNK_ACCELERATION,
    S_TRUNK_ANGLE,
    S_TRUNK_VELOCITY,
    new_commands,
    new_sensors,
)
from exo_cli.plant.sim.plant import SimElement, SimPlant
from exo_cli.protocol.load import Protocol
from exo_cli.protocol.schema import Subject, TimingConfig
from exo_cli.rig.dbc import RigDatabase, codec_for, load_database
from exo_cli.rig.imu import encode_frame

WATCHDOG_S = 0.020  #: rig-interface.md: "when no DriveCommand arrives for 20 ms, the drive disables"
FAULTS = (
    "drive_silent",  # no DriveStatus / DriveSensors any more (the drive keeps applying commands)
    "sensors_silent",  # DriveStatus goes on, DriveSensors (the load cell) stops
    "imu_stop",  # no IMU frames
    "imu_freeze",  # the IMU repeats its last frame, byte for byte
    "imu_garbage",  # random bytes instead of frames
    "imu_bad_crc",  # frames whose CRC is wrong
    "imu_nan",  # frames with a valid CRC and a non-finite pitch
    "force_spike",  # cable_force + spike_n for duration_s
    "fault_flag",  # the drive raises flags (default bit 1, fault) and disables the motor
    "watchdog_trip",  # the drive trips its command watchdog (as if commands were lost)
    "ignore_commands",  # keeps answering, applies no new command; echo=True: counter_echo advances
)


def inherent_link_delays(tick_s: float) -> tuple[float, float]:
    """(command, sensor) delay, in s, that the emulated link adds on its own to the simulated
    plant inside, counted as :class:`~exo_cli.plant.sim.plant.SimPlant` counts its transport
    delays (``design/plant.md``: a command computed from the sample of host tick n takes effect
    ``can_delay_s`` after tick n's time, and a sample is ``sensor_delay_s`` old at the host).

    From the tick structure of the emulator (one physics tick per ``tick_s`` of the wall clock,
    the DriveStatus + DriveSensors of a command sent as it arrives, carrying the latest physics
    tick's snapshot) and of the host (each tick: drain the bus and the IMU line, compute, send one
    DriveCommand; the reply is read at the next tick's drain, ``exo_cli.rig.drive.DriveLink.poll``).
    With the physics tick falling between the host's send and its next drain (the usual phase:
    the host's compute time is a fraction of the tick) the host reads at tick n

    * the IMU frame of the physics tick just before tick n, the one that first took command n-1
      (the subject's clock: the IMU's sim time at tick n is what the plant's is at tick n), and
    * the drive's snapshot of the physics tick before that one (it left with the reply to
      command n-1, sent before that tick had run): one tick older than the IMU;

    and command n is taken by the physics tick after tick n's send, which integrates from the
    sim time the IMU showed at tick n: it adds nothing. So (0, one tick); the round trip (one
    tick) does not depend on the phase. When the physics tick instead falls inside the host's
    compute window (between its drain and its send) the split is (one tick, 0), the round trip
    the same. The host's tick is taken to be the emulator's (both the protocol's rate). This
    replaces 0.6 ms + 1.5 ms, which counted the reply as read a tick late, as the host's drain
    did before it stopped at the reply (``DriveLink.poll``): the emulated round trip came out
    1.1 ms short. ``tests/rig/test_rig_emulator_delays.py`` checks it tick by tick on a fake
    clock; ``benchmarks/emulator_link_ticks.py`` counts it on a live emulator and
    ``benchmarks/emulator_delays.py`` measures the round trip on recorded trials.
    """
    return 0.0, tick_s


def emulated_drive_delays(can_delay_s: float, sensor_delay_s: float, tick_s: float) -> tuple[float, float]:
    """The (can_delay_s, sensor_delay_s) to configure the emulator's simulated plant with so
    that the emulated rig's round trip is the configured one: the inherent part
    (:func:`inherent_link_delays`) subtracted. The sensor side keeps whole ticks only, the rest
    goes to the command side: a fractional sensor delay would make the simulated plant
    interpolate two ticks of the drive's readings (``kernel.read_sensors``), and a real link
    delivers them as they are (``exo identify`` takes a rig file's force as not interpolated;
    an interpolated one reads as a slower load-cell filter). The split is thus off by less than
    a tick (the sum, all a recording tells, is kept); a round trip shorter than the inherent one
    cannot be emulated, the emulated rig then has the inherent one."""
    inherent_cmd, inherent_sensor = inherent_link_delays(tick_s)
    round_trip = can_delay_s + sensor_delay_s - inherent_cmd - inherent_sensor
    sensor = max(0.0, math.floor((sensor_delay_s - inherent_sensor) / tick_s + 1e-9) * tick_s)
    cmd = round_trip - sensor
    if cmd < 0.0:
        cmd, sensor = 0.0, max(0.0, round_trip)  # only when can_delay_s < inherent_cmd (never at 0)
    return max(0.0, cmd), sensor


@dataclass
class _Schedule:
    fault: str
    after_enable_s: float
    options: dict[str, Any]
    fired: bool = False


@dataclass
class EmulatorStats:
    commands: int = 0
    bad_commands: int = 0
    replies: int = 0
    watchdog_trips: int = 0
    imu_frames: int = 0
    imu_dropped: int = 0
    overruns: int = 0
    sessions: int = 0
    send_errors: int = 0
    injected: dict[str, float] = field(default_factory=dict)  #: when each switch was turned on
    #: when each fault first showed on the wire (the first frame it changed or left out)
    effect: dict[str, float] = field(default_factory=dict)


class PtyLink:
    """A pseudo-terminal: the emulator writes the master side, the host opens :attr:`port`.

    Raw mode (no line discipline: every byte passes as is) and a non-blocking master, so that
    a host that does not read costs frames (as on a real line), never a blocked emulator.
    """

    def __init__(self) -> None:
        import termios
        import tty

        self.master, self.slave = os.openpty()
        tty.setraw(self.slave, termios.TCSANOW)
        os.set_blocking(self.master, False)
        self.port = os.ttyname(self.slave)

    def write(self, data: bytes) -> bool:
        try:
            return os.write(self.master, data) == len(data)
        except (BlockingIOError, OSError):
            return False

    def close(self) -> None:
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)


class SerialLink:
    """An existing serial port (a null-modem cable, a socat pair) opened with pyserial."""

    def __init__(self, port: str, baudrate: int) -> None:
        import serial

        self.ser = serial.serial_for_url(port, baudrate=baudrate, write_timeout=0)
        self.port = port

    def write(self, data: bytes) -> bool:
        try:
            return int(self.ser.write(data) or 0) == len(data)
        except Exception:
            return False

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.ser.close()


def emulated_sim_plant(
    protocol: Protocol,
    subject: Subject,
    seed: int,
    *,
    imu_rate_hz: float | None = None,
    timing: TimingConfig | None = None,
) -> SimPlant:
    """The subject's simulated plant with the part of the simulated CAN transport that the
    emulated link adds itself taken out (:func:`emulated_drive_delays`) and the IMU at the rig's rate."""
    params = protocol.sim_params[subject.id]
    timing = timing or protocol.body.timing
    can_delay_s, sensor_delay_s = emulated_drive_delays(
        params.drive.can_delay_s, params.drive.sensor_delay_s, 1.0 / timing.rate_hz
    )
    drive = replace(params.drive, can_delay_s=can_delay_s, sensor_delay_s=sensor_delay_s)
    imu = params.imu if imu_rate_hz is None else replace(params.imu, rate_hz=float(imu_rate_hz))
    params = replace(params, drive=drive, imu=imu)
    index = [s.id for s in protocol.subjects].index(subject.id)
    element = SimElement(params=params, motion=subject.motion, seed=seed, subject_index=index)
    return SimPlant([element], timing)


class RigEmulator:
    """The drive and the IMU of rig-interface.md on ``bus`` and a serial line."""

    def __init__(
        self,
        bus: Any,
        protocol: Protocol,
        subject: Subject,
        *,
        seed: int = 0,
        imu_rate_hz: float = 500.0,
        imu_port: str | None = None,
        imu_baudrate: int = 921_600,
        idle_reset_s: float = 1.0,
        timing: TimingConfig | None = None,
        db: RigDatabase | None = None,
        own_bus: bool = False,
        watchdog_s: float = WATCHDOG_S,
        direction: int = 1,
    ) -> None:
        if direction not in (1, -1):
            raise ValueError(f"direction must be 1 or -1, not {direction}")
        #: rig-interface.md Directions: +1 the drive's positive velocity and current wind cable in;
        #: -1 a rig wired the other way round: the sign of every command and of the measured
        #: velocity, current and position flips at this drive's wire (cable_force does not)
        self.direction = direction
        self.bus = bus
        self.own_bus = own_bus  #: shut the bus down on close
        #: rig-interface.md: 20 ms. Longer only to dry-run on a machine that freezes for longer
        #: (the host would then also see its drive timeout and stop; see stall_probe)
        self.watchdog_s = float(watchdog_s)
        self.protocol = protocol
        self.subject = subject
        self.seed = seed
        self.timing = timing or protocol.body.timing
        self.imu_rate_hz = float(imu_rate_hz)
        self.idle_reset_s = idle_reset_s
        self.db = db or load_database()
        self._status_codec, self._sensors_codec = codec_for(self.db.status), codec_for(self.db.sensors)
        import can

        self._message = can.Message
        self.link: PtyLink | SerialLink = SerialLink(imu_port, imu_baudrate) if imu_port else PtyLink()
        self.stats = EmulatorStats()
        self.dt = 1.0 / self.timing.rate_hz
        self._cmd_in = np.zeros((1, 3))
        self._sens = new_sensors(1)
        self._zero_cmd = new_commands(1)
        self._lock = threading.Lock()
        self._faults: dict[str, dict[str, Any]] = {}
        self._schedules: list[_Schedule] = []
        self._stop = threading.Event()
        self._rng = random.Random(seed)
        #: the subject of the standing sim starts its protocol (the lead-in ends, it bends) if the
        #: host takes longer than that to enable: before half the lead-in it is swapped for a fresh one
        self._standing_limit_s = 0.5 * self.timing.lead_in_s
        self._standing: SimPlant | None = None
        self._new_session_state()
        self._threads = [
            threading.Thread(target=self._rx_run, name="emu-rx", daemon=True),
            threading.Thread(target=self._physics_run, name="emu-physics", daemon=True),
        ]

    # --- state -------------------------------------------------------------------------------
    def _new_session_state(self) -> None:
        """Power-up state: a fresh subject standing, the drive disabled and waiting for the
        re-arm sequence (no command has arrived, so its watchdog has tripped)."""
        self.sim = self._build_sim(0)
        #: the subject as it is at the end of the tare: swapped in at the first enable
        self._cued_sim: SimPlant | None = self._build_sim(int(round(self.timing.tare_s * self.timing.rate_hz)))
        self.sim.read(self._sens)
        self._active = False  #: the host has started a session (the subject's clock runs)
        self._latched = True  #: disabled until mode 0 then mode 1/2 (rig-interface.md)
        self._wd_flag = True
        self._fault_flags = 0
        self._cmd: tuple[int, float, float] = (0, 0.0, 0.0)
        self._echo = 0
        self._last_cmd_s = 0.0
        self.enabled_since: float | None = None
        self._snap = self._snapshot()
        self._imu_seq = 0
        self._imu_j = -1
        self._last_frame = b""
        self._spike_until = 0.0
        self._faults.clear()
        for s in self._schedules:
            s.fired = False

    def _build_sim(self, standing_ticks: int) -> SimPlant:
        """The subject's simulated plant, advanced ``standing_ticks`` with the drive disabled."""
        sim = emulated_sim_plant(
            self.protocol, self.subject, self.seed, imu_rate_hz=self.imu_rate_hz, timing=self.timing
        )
        for _ in range(standing_ticks):
            sim.command(self._zero_cmd)
            sim.advance()
        return sim

    def _snapshot(self) -> tuple[float, float, float, float, int]:
        s = self._sens[0]
        on = (int(s[S_DRIVE_FLAGS]) & FLAG_ENABLED) and not self._latched and not self._fault_flags
        enabled = FLAG_ENABLED if on else 0
        return (
            float(s[S_MOTOR_VELOCITY]),
            float(s[S_MOTOR_CURRENT]),
            float(s[S_FORCE]),
            float(s[S_MOTOR_POSITION]),
            enabled,
        )

    @property
    def imu_port(self) -> str:
        """The serial port the host must open (``[imu] port`` of its rig file)."""
        return self.link.port

    # --- fault switches ----------------------------------------------------------------------
    def inject(self, fault: str, **options: Any) -> float:
        """Turn a fault switch on now; return when it took effect (``time.perf_counter``)."""
        if fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r} (known: {', '.join(FAULTS)})")
        now = time.perf_counter()
        if fault == "force_spike":
            options.setdefault("spike_n", 1000.0)
            self._spike_until = now + float(options.get("duration_s", 0.005))
        elif fault == "fault_flag":
            flags = int(options.get("flags", FLAG_FAULT))
            self._fault_flags = flags
            self.sim.inject_fault(0, flags)
            self._latched = True
        elif fault == "watchdog_trip":
            self._trip()
        elif fault == "imu_freeze":
            options.setdefault("frame", self._last_frame)
        self._faults[fault] = options
        self.stats.injected[fault] = now
        self.stats.effect.pop(fault, None)
        return now

    def _effect(self, fault: str) -> None:
        if fault not in self.stats.effect:
            self.stats.effect[fault] = time.perf_counter()

    def clear(self, fault: str) -> None:
        """Turn a switch off (a fault flag stays latched until the re-arm sequence)."""
        self._faults.pop(fault, None)
        if fault == "fault_flag":
            self._fault_flags = 0
            self.sim.inject_fault(0, 0)

    def inject_after_enable(self, fault: str, after_s: float, **options: Any) -> None:
        """Inject ``fault`` ``after_s`` after the host first enables the drive (mode 1 or 2) in
        a session; fired by the physics thread, timed by its clock."""
        if fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r} (known: {', '.join(FAULTS)})")
        self._schedules.append(_Schedule(fault, after_s, options))

    def _trip(self) -> None:
        self._latched = True
        self._wd_flag = True
        self.stats.watchdog_trips += 1

    # --- threads -----------------------------------------------------------------------------
    def start(self) -> RigEmulator:
        for t in self._threads:
            t.start()
        return self

    def _rx_run(self) -> None:
        bus = self.bus
        cmd_id = self.db.command.frame_id
        codec = codec_for(self.db.command)  # struct from the DBC (exo_cli.rig.dbc.FrameCodec)
        decode = codec.decode
        iv, ic, im, ik = (codec.names.index(n) for n in ("velocity_ref", "current_ref", "mode", "counter"))
        perf = time.perf_counter
        while not self._stop.is_set():
            try:
                msg = bus.recv(0.01)
            except Exception:
                if self._stop.wait(0.01):
                    break
                continue
            if msg is None or msg.arbitration_id != cmd_id or msg.is_extended_id:
                continue
            if msg.is_remote_frame or msg.is_error_frame:
                continue
            now = perf()
            try:
                d = decode(msg.data)
            except Exception:
                self.stats.bad_commands += 1
                continue
            sign = self.direction  # the drive's shaft direction into the plant's (positive winds in)
            with self._lock:
                self._on_command(now, int(d[im]), sign * float(d[iv]), sign * float(d[ic]), int(d[ik]))
                self._reply()

    def _on_command(self, now: float, mode: int, vel: float, cur: float, counter: int) -> None:
        self.stats.commands += 1
        self._last_cmd_s = now
        if not self._active:
            self._active = True
            self.stats.sessions += 1
        ignore = self._faults.get("ignore_commands")
        if ignore is not None:
            self._effect("ignore_commands")
            if ignore.get("echo", False):
                self._echo = counter
            return
        self._echo = counter
        if mode not in (0, 1, 2):
            mode = 0  # an undefined mode is no torque
        if self._latched:
            # rig-interface.md: disabled until a mode-0 command, then mode 1 or 2
            if mode == 0 and not self._fault_flags:
                self._latched = False
                self._wd_flag = False
            self._cmd = (0, 0.0, 0.0)
            return
        self._cmd = (mode, vel, cur)
        if mode != 0 and self.enabled_since is None:
            self.enabled_since = now

    def _reply(self) -> None:
        """DriveStatus, then DriveSensors (rig-interface.md: "sent right after DriveStatus")."""
        faults = self._faults
        if "drive_silent" in faults:
            self._effect("drive_silent")
            return
        vel, cur, force, pos, enabled = self._snap
        sign = self.direction  # the plant's direction into the drive's
        vel, cur, pos = sign * vel, sign * cur, sign * pos
        if self._latched or self._fault_flags:
            enabled = 0  # a fault or a trip disables at once, whatever the last physics tick said
        flags = enabled | self._fault_flags | (FLAG_WATCHDOG if self._wd_flag else 0)
        spike = faults.get("force_spike")
        if spike is not None:
            if time.perf_counter() < self._spike_until:
                force += float(spike["spike_n"])
                self._effect("force_spike")
            else:
                faults.pop("force_spike", None)
        try:
            # clamped into the DBC ranges: an emulator never sends a frame the drive could not
            values = {
                "velocity": _clamp(vel, 2.1e6),
                "current": _clamp(cur, 32.7),
                "flags": flags & 0xFF,
                "counter_echo": self._echo,
            }
            status = self._status_codec.encode(*(values[n] for n in self._status_codec.names))
            message = self._message
            self.bus.send(message(arbitration_id=self.db.status.frame_id, data=status, is_extended_id=False))
            if self._fault_flags and "fault_flag" in faults:
                self._effect("fault_flag")
            if self._wd_flag and "watchdog_trip" in faults:
                self._effect("watchdog_trip")
            if "sensors_silent" in faults:
                self._effect("sensors_silent")
            else:
                sv = {"cable_force": _clamp(force, 2.1e7), "position": _clamp(pos, 2.1e5)}
                sensors = self._sensors_codec.encode(*(sv[n] for n in self._sensors_codec.names))
                self.bus.send(message(arbitration_id=self.db.sensors.frame_id, data=sensors, is_extended_id=False))
            self.stats.replies += 1
        except Exception:
            self.stats.send_errors += 1

    def _physics_run(self) -> None:
        perf = time.perf_counter
        dt = self.dt
        deadline = perf()
        wall_ticks = 0
        while not self._stop.is_set():
            deadline += dt
            remaining = deadline - perf()
            if remaining > 0:
                time.sleep(remaining)
            now = perf()
            if now - deadline > 0.05:  # far behind (a stalled machine): resynchronise
                self.stats.overruns += 1
                deadline = now
            wall_ticks += 1
            if (
                self._active
                and self.enabled_since is None
                and self._standing is None
                and (float(self._sens[0, S_TIME]) > self._standing_limit_s)
            ):
                # the host has not enabled the drive yet (its set-up took longer than the lead-in):
                # a fresh standing subject, built here outside the lock, replaces this one before
                # it would start its first bend
                self._standing = self._build_sim(0)
            with self._lock:
                if self._standing is not None:
                    if self.enabled_since is None:
                        self.sim = self._standing
                    self._standing = None
                self._physics_tick(now, wall_ticks)

    def _physics_tick(self, now: float, wall_ticks: int) -> None:
        if self._active:
            if not self._latched and now - self._last_cmd_s > self.watchdog_s:
                self._trip()  # rig-interface.md: the 20 ms command watchdog
            if now - self._last_cmd_s > self.idle_reset_s:
                self._new_session_state()  # the host has gone: the next one gets a fresh subject
                return
            if self.enabled_since is not None and self._cued_sim is not None:
                self.sim, self._cued_sim = self._cued_sim, None  # the subject's clock: the host's
                if self._fault_flags:
                    self.sim.inject_fault(0, self._fault_flags)
            cmd = self._cmd_in
            mode, vel, cur = (0, 0.0, 0.0) if (self._latched or self._fault_flags) else self._cmd
            cmd[0, C_MODE] = mode
            cmd[0, C_VELOCITY_REF] = vel
            cmd[0, C_CURRENT_REF] = cur
            self.sim.command(cmd)
            self.sim.advance()
            self.sim.read(self._sens)
            self._snap = self._snapshot()
            j = int(math.floor(float(self._sens[0, S_TIME]) * self.imu_rate_hz + 1e-9))
            for s in self._schedules:
                if not s.fired and self.enabled_since is not None and now - self.enabled_since >= s.after_enable_s:
                    s.fired = True
                    self.inject(s.fault, **s.options)
        else:
            j = int(math.floor(wall_ticks * self.dt * self.imu_rate_hz + 1e-9))
        if j != self._imu_j:
            self._imu_j = j
            self._send_imu(now)

    def _send_imu(self, now: float) -> None:
        faults = self._faults
        for name in ("imu_stop", "imu_freeze", "imu_garbage", "imu_bad_crc", "imu_nan"):
            if name in faults:
                self._effect(name)
        if "imu_stop" in faults:
            return
        if "imu_freeze" in faults:
            frame = faults["imu_freeze"].get("frame") or self._last_frame
        elif "imu_garbage" in faults:
            frame = bytes(self._rng.getrandbits(8) for _ in range(22))
        else:
            s = self._sens[0]
            self._imu_seq = (self._imu_seq + 1) & 0xFFFF
            pitch = math.nan if "imu_nan" in faults else math.degrees(float(s[S_TRUNK_ANGLE]))
            frame = encode_frame(
                self._imu_seq,
                int(now * 1e6),
                pitch,
                math.degrees(float(s[S_TRUNK_VELOCITY])),
                math.degrees(float(s[S_TRUNK_ACCELERATION])),
                corrupt_crc="imu_bad_crc" in faults,
            )
            if "imu_bad_crc" not in faults and "imu_nan" not in faults:
                self._last_frame = frame
        if frame and self.link.write(frame):
            self.stats.imu_frames += 1
        else:
            self.stats.imu_dropped += 1

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t.is_alive():
                t.join(timeout=1.0)
        self.link.close()
        if self.own_bus:
            with contextlib.suppress(Exception):
                self.bus.shutdown()

    def __enter__(self) -> RigEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def _clamp(value: float, limit: float) -> float:
    if not math.isfinite(value):
        return 0.0
    return limit if value > limit else (-limit if value < -limit else value)
