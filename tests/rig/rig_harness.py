"""Shared pieces of the rig tests: an emulated rig on python-can's ``virtual`` bus and a
pseudo-terminal, a separate bus listener that timestamps every DriveCommand, protocols and rig
files written for a test, and the machine-stall correction.

Why a stall correction: the machines these tests run on are virtual and at times freeze as a
whole (every process stops) for 10-140 ms, a few times a second (``exo_cli.rig.stall_probe``,
a separate process that only sleeps, measures it). While the machine stands still no code
runs, the host's and the emulator's alike, so a latency measured on the wall clock across a
freeze is the freeze, not the host. The fault tests subtract the time the probe saw the machine
frozen inside the measured interval, report both figures, and repeat an attempt that a freeze
disturbed before the fault was injected.
"""

from __future__ import annotations

import re
import struct
import threading
import time
import tomllib
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from exo_cli.protocol import load_protocol
from exo_cli.protocol.load import Protocol
from exo_cli.protocol.schema import Subject

ROOT = Path(__file__).resolve().parents[2]
BASE_PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"
COMMAND_ID = 0x200  # rig-interface.md: DriveCommand
TICK_S = 0.001  # 1 kHz (the protocol's rate)
#: scheduling allowance on top of timeout + ticks. In these tests one process holds the
#: emulator, the host and the listener, so a fault travels through up to four threads (the
#: emulator's receive thread, the host's CAN or IMU receive thread, the control loop, the
#: listener), each of which may wait one thread switch interval (0.5 ms while the rig is open)
#: for the interpreter lock: 2 ms; plus the loop's own tick lateness (p99.9 target 0.5 ms).
#: With a real drive only the host's receive thread, the loop and the bus remain.
MARGIN_S = 0.0025
#: the stall probe reports wake-ups later than this (its sleep is 0.5 ms)
PROBE_THRESHOLD_S = 0.001
PROBE_PERIOD_S = 0.0005

#: timeouts that the machine's freezes would trip: relaxed in tests that are not about them
RELAXED_SAFETY = {"drive_timeout_s": 0.1, "imu_timeout_s": 0.2, "max_counter_lag": 100}
#: and, for a whole trial, the tick-to-tick plausibility checks: after a freeze the emulated
#: subject (like a real one) has moved on, and one tick sees the whole step
RELAXED_TRIAL_SAFETY = {**RELAXED_SAFETY, "max_angle_step_rad": 1.0, "max_force_rate_n_s": 1e6}
RELAXED_LIMITS = {"drive_timeout_s": 0.1, "imu_timeout_s": 0.2}
RELAXED_WATCHDOG_S = 0.2


def dump_toml(data: dict[str, Any]) -> str:
    """A small TOML writer for protocol tables (scalars, tables, arrays of tables)."""
    lines: list[str] = []

    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, list):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        raise TypeError(type(v))

    def table(prefix: str, d: dict[str, Any]) -> None:
        subs = []
        for k, v in d.items():
            if isinstance(v, dict) or (isinstance(v, list) and v and all(isinstance(x, dict) for x in v)):
                subs.append((k, v))
            else:
                lines.append(f"{k} = {scalar(v)}")
        for k, v in subs:
            name = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                lines.append(f"\n[{name}]")
                table(name, v)
            else:
                for item in v:
                    lines.append(f"\n[[{name}]]")
                    table(name, item)

    table("", data)
    return "\n".join(lines) + "\n"


def write_protocol(path: Path, *, timing: dict[str, Any], safety: dict[str, Any] | None = None) -> Path:
    """The bundled protocol with ``timing`` and ``safety`` keys replaced, written to ``path``."""
    data = tomllib.loads(BASE_PROTOCOL.read_text(encoding="utf-8"))
    data["timing"].update(timing)
    data["safety"].update(safety or {})
    path.write_text(dump_toml(data), encoding="utf-8")
    return path


#: a short trial for the fault tests: 0.05 s tare, enable, the fault 0.05 s later
FAULT_TIMING = {
    "cycles": 1,
    "flexion_s": 1.0,
    "extension_s": 1.0,
    "lead_in_s": 0.5,
    "tare_s": 0.05,
    "ramp_s": 0.05,
    "lead_out_s": 0.2,
}
#: the end-to-end trial: one cycle of 2 s + 2 s (a faster stoop trips the emulated rig's 250 N
#: limit), the shortest standing periods the protocol allows around it (lead_in_s >= 0.5 s,
#: lead_out_s >= 0.2 s: protocol/schema.py): 4.7 s in real time
E2E_TIMING = {
    "cycles": 1,
    "flexion_s": 2.0,
    "extension_s": 2.0,
    "lead_in_s": 0.5,
    "tare_s": 0.2,
    "ramp_s": 0.25,
    "lead_out_s": 0.2,
}


def write_rig_file(
    path: Path, channel: str, imu_port: str, limits: dict[str, Any] | None = None, extra: str = ""
) -> Path:
    """A rig file naming the emulated bus and port; ``extra``: more tables, as TOML text."""
    lim = "".join(f"{k} = {v!r}\n" for k, v in (limits or {}).items())
    path.write_text(
        f'[can]\ninterface = "virtual"\nchannel = "{channel}"\nbitrate = 1000000\n\n'
        f'[imu]\nport = "{imu_port}"\nbaudrate = 921600\n\n[limits]\n{lim}\n{extra}',
        encoding="utf-8",
    )
    return path


class Frame(NamedTuple):
    t: float  #: arrival at the listener, time.perf_counter
    mode: int  #: byte 6
    counter: int  #: byte 7
    velocity_ref: float  #: bytes 0-3, rad/s
    current_ref: float  #: bytes 4-5, A
    stamp: float  #: the sender's time.time() (the virtual bus stamps it at send)


class FrameListener:
    """A separate python-can ``virtual`` bus on the rig's channel: every DriveCommand with the
    ``time.perf_counter`` of its arrival, its mode and counter unpacked by hand from the bytes
    (rig-interface.md: byte 6 mode, byte 7 counter), independent of the DBC file."""

    def __init__(self, channel: str) -> None:
        import can

        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frames: list[Frame] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="test-listener", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        perf = time.perf_counter
        while True:
            msg = self.bus.recv(0.01)
            if msg is None:
                if self._stop.is_set():
                    break  # only once everything queued has been read
                continue
            t = perf()
            if msg.arbitration_id == COMMAND_ID and len(msg.data) == 8:
                vel, cur, mode, counter = struct.unpack("<ihBB", bytes(msg.data))
                self.frames.append(Frame(t, mode, counter, vel * 0.001, cur * 0.001, float(msg.timestamp)))

    def first_mode0_after(self, t0: float) -> float | None:
        for f in list(self.frames):
            if f.t >= t0 and f.mode == 0:
                return f.t
        return None

    def first_mode0_frame_after(self, t0: float) -> Frame | None:
        for f in list(self.frames):
            if f.t >= t0 and f.mode == 0:
                return f
        return None

    def first_enable(self) -> float | None:
        for f in list(self.frames):
            if f.mode in (1, 2):
                return f.t
        return None

    def hold_after(self, t0: float, plant: Any) -> tuple[float, int]:
        """How long (s) the host kept sending mode 0 after it decided to stop (the plant's
        latch time, just before the first mode-0 frame) to the last mode-0 frame the listener
        received, by the host's own send time of that frame (``DriveLink.send_times``, looked
        up by its counter: independent of when this thread got to read it); and how many
        mode-0 frames came from ``t0`` on."""
        zeros = [f for f in list(self.frames) if f.t >= t0 and f.mode == 0]
        if not zeros or plant._stop_s is None:
            return 0.0, len(zeros)
        return plant.link.send_times[zeros[-1].counter] - plant._stop_s, len(zeros)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.bus.shutdown()


@dataclass
class EmulatedRig:
    emulator: Any
    listener: FrameListener
    rig_path: Path
    channel: str


@contextmanager
def emulated_rig(
    tmp_path: Path,
    protocol: Protocol,
    subject: Subject,
    *,
    limits: dict[str, Any] | None = None,
    watchdog_s: float = 0.020,
    seed: int = 0,
    direction: int = 1,
    rig_extra: str = "",
) -> Iterator[EmulatedRig]:
    """A rig emulator on a fresh virtual channel and a pseudo-terminal, a listener on the same
    channel, and a rig file that names both (``rig_extra``: more tables; ``direction=-1``: the
    emulated rig is wired the other way round)."""
    import can

    from exo_cli.rig.emulator import RigEmulator

    channel = f"rig-{uuid.uuid4().hex[:8]}"
    emu = RigEmulator(
        can.Bus(interface="virtual", channel=channel),
        protocol,
        subject,
        seed=seed,
        own_bus=True,
        watchdog_s=watchdog_s,
        direction=direction,
    )
    emu.start()
    listener = FrameListener(channel)
    rig = write_rig_file(tmp_path / "rig.toml", channel, emu.imu_port, limits, rig_extra)
    try:
        yield EmulatedRig(emu, listener, rig, channel)
    finally:
        listener.close()
        emu.close()


def run_trial_cli(proto_path: Path, rig_path: Path, out: Path, subject: str = "S1") -> Any:
    """``exo run-trial PROTO --plant rig --rig RIG -s SUBJECT -q -o OUT`` in this process, as a
    user runs it against the emulator (typer's CliRunner result)."""
    from typer.testing import CliRunner

    from exo_cli.cli.main import app

    args = ["run-trial", str(proto_path), "--plant", "rig", "--rig", str(rig_path), "-s", subject, "-q", "-o", str(out)]
    return CliRunner().invoke(app, args)


#: a stop that a stall of any CPU, or of this process, this long explains is repeated (the
#: relaxed drive timeout is 0.1 s: the host ran late while its replies waited)
DISTURBED_S = 0.04


@dataclass
class CliTrial:
    """``exo run-trial --plant rig`` on a fresh emulated rig, attempt by attempt
    (:func:`cli_trial_on_emulated_rig`): the last attempt's output, frames and emulator."""

    proto_path: Path
    result: Any  #: typer's CliRunner result of the last attempt
    frames: list[Frame]  #: every DriveCommand of the last attempt, as the listener received it
    sessions: int  #: the emulator's sessions in the last attempt
    notes: list[str]  #: one line per attempt that did not complete
    explained: bool  #: each of those was a stop (exit 3) that a stall of the machine explains

    @property
    def completed(self) -> bool:
        return self.result.exit_code == 0 and self.explained

    @property
    def path(self) -> Path:
        """The trial file the last attempt wrote (its ``wrote PATH (status, ...)`` line)."""
        m = re.search(r"wrote (\S+) \(\w+", self.result.output)
        assert m, self.result.output
        return Path(m.group(1))


def cli_trial_on_emulated_rig(
    tmp_path: Path, proto_path: Path, stall_probe: Any, lock_probe: Any, *, rig_extra: str = "", attempts: int = 4
) -> CliTrial:
    """``exo run-trial PROTO --plant rig`` of subject S1 on a fresh emulated rig (relaxed limits
    and watchdog), repeated (at most ``attempts`` times) only while it stops with exit 3 and the
    stall probe or the lock probe saw a stall longer than :data:`DISTURBED_S` meanwhile; any
    other failure is returned at once, with ``explained`` false."""
    proto = load_protocol(proto_path)
    subj = proto.subject("S1")
    notes: list[str] = []
    for attempt in range(1, attempts + 1):
        d = tmp_path / f"attempt{attempt}"
        d.mkdir()
        with emulated_rig(
            d, proto, subj, limits=RELAXED_LIMITS, watchdog_s=RELAXED_WATCHDOG_S, rig_extra=rig_extra
        ) as rig:
            t0 = time.perf_counter()
            res = run_trial_cli(proto_path, rig.rig_path, d / "out")
            t1 = time.perf_counter()
            time.sleep(0.2)  # the plant closes itself 100 ms after the loop's last safe stop
            run = CliTrial(proto_path, res, list(rig.listener.frames), rig.emulator.stats.sessions, notes, True)
        if res.exit_code == 0:
            return run
        stall = max(stall_probe.longest(t0, t1), lock_probe.longest(t0, t1))
        notes.append(
            f"attempt {attempt}: exit {res.exit_code}: {res.output.strip()[-300:]} (longest stall {stall * 1e3:.0f} ms)"
        )
        print(notes[-1])
        if not (res.exit_code == 3 and stall > DISTURBED_S):
            run.explained = False
            return run
    return run


class LockProbe:
    """The same measurement inside this process: a thread that sleeps 0.5 ms at a time and
    records when it woke later than the threshold. A late wake-up here that the machine probe
    did not see means some thread of this process held the interpreter lock (the emulator, the
    listener, the trial writer's h5py calls and the host share it in these tests)."""

    def __init__(self, threshold_s: float = PROBE_THRESHOLD_S, period_s: float = PROBE_PERIOD_S) -> None:
        self.threshold_s, self.period_s = threshold_s, period_s
        self.stalls: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lock-probe", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        perf = time.perf_counter
        last = perf()
        while not self._stop.is_set():
            time.sleep(self.period_s)
            now = perf()
            if now - last > self.threshold_s:
                self.stalls.append((last, now))
            last = now

    def longest(self, t0: float, t1: float) -> float:
        return max((min(b, t1) - max(a, t0) for a, b in list(self.stalls) if b > t0 and a < t1), default=0.0)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)


def machine_stall_s(probe: Any, t0: float, t1: float) -> float:
    """Time the whole machine stood still inside [t0, t1] according to the stall probe (every
    CPU at once: nothing could run), less each probe's own sleep."""
    return float(probe.frozen_s(t0, t1, less_s=PROBE_PERIOD_S))


@dataclass
class FaultRun:
    fault: str
    status: str
    reason: str
    path: Path
    injected_s: float | None
    first_mode0_s: float | None
    stall_s: float
    attempts: int
    mode0_frames: int = 0
    mode0_span_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def latency_s(self) -> float:
        assert self.injected_s is not None and self.first_mode0_s is not None
        return self.first_mode0_s - self.injected_s

    @property
    def net_latency_s(self) -> float:
        return self.latency_s - self.stall_s


def run_on_emulated_rig(
    rig: EmulatedRig,
    protocol_path: Path,
    subject_id: str,
    out: Path,
) -> tuple[Any, Any]:
    """``open_rig_plant`` + ``run_session`` the way ``exo run-trial --plant rig`` does."""
    from exo_cli.rig.session import open_rig_plant
    from exo_cli.run.session import SessionOptions, run_session

    proto = load_protocol(protocol_path)
    subj = proto.subject(subject_id)
    plant = open_rig_plant(rig.rig_path, proto, subj)
    try:
        result = run_session(proto, [subj], SessionOptions(out=out, force=True), plant=plant)
    finally:
        plant.close()
    return result, plant
