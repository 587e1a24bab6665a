"""The control loop, the same for the simulated plant and the rig.

Per tick: wait for the tick (rig: absolute deadline), read the latest sensor sample, apply the
tare, let the supervisor check it, step the controller (or hold mode 0 during the tare and
after a stop), send the command, record the row into the preallocated buffer, and let the plant
advance. No h5py, no allocation, no imports in the tick; the writer thread does the file.
"""

from __future__ import annotations

import gc
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from exo_cli.control.controller import Controller
from exo_cli.plant.base import (
    C_CURRENT_REF,
    C_MODE,
    C_VELOCITY_REF,
    MODE_CURRENT,
    MODE_VELOCITY,
    S_FORCE,
    S_MOTOR_CURRENT,
    S_MOTOR_POSITION,
    S_MOTOR_VELOCITY,
    S_TRUNK_ACCELERATION,
    S_TRUNK_ANGLE,
    S_TRUNK_VELOCITY,
    Plant,
    new_commands,
    new_sensors,
)
from exo_cli.protocol.schema import TimingConfig
from exo_cli.run import realtime as realtime_mod
from exo_cli.run.clock import RealTimeClock, SimClock
from exo_cli.run.cues import clock_params, cue_at
from exo_cli.run.tare import Tare
from exo_cli.safety import supervisor as sup
from exo_cli.trial.schema import SIGNALS
from exo_cli.trial.writer import BackgroundWriter, SampleBuffer
from exo_cli.trial.writer_process import ProcessWriter

ProgressFn = Callable[[int, int, int], None]  # (tick, cycle, phase)


@nb.njit(cache=True)
def record(
    sig: np.ndarray,
    k: int,
    t: float,
    sensors: np.ndarray,
    commands: np.ndarray,
    force_ref: np.ndarray,
    cycle: int,
    phase: int,
) -> None:
    """Row ``k`` of ``/signals`` for every plant, in the order of ``trial.schema.SIGNALS``."""
    for b in range(sig.shape[0]):
        row = sig[b, k]
        row[0] = t
        row[1] = sensors[b, S_TRUNK_ANGLE]
        row[2] = sensors[b, S_TRUNK_VELOCITY]
        row[3] = sensors[b, S_TRUNK_ACCELERATION]
        row[4] = force_ref[b]
        row[5] = sensors[b, S_FORCE]
        row[6] = sensors[b, S_MOTOR_CURRENT]
        row[7] = sensors[b, S_MOTOR_VELOCITY]
        mode = commands[b, C_MODE]
        row[8] = commands[b, C_VELOCITY_REF] if mode == MODE_VELOCITY else 0.0
        row[9] = commands[b, C_CURRENT_REF] if mode == MODE_CURRENT else 0.0
        row[10] = cycle
        row[11] = phase
        row[12] = mode
        row[13] = sensors[b, S_MOTOR_POSITION]


@dataclass
class Stop:
    tick: int
    time_s: float
    code: int
    reason: str


@dataclass
class LoopResult:
    rows: np.ndarray  #: rows recorded per plant
    stops: list[Stop | None]
    tare_angle_rad: np.ndarray
    tare_force_n: np.ndarray
    wall_s: float
    timing: dict[str, float] = field(default_factory=dict)


class ControlLoop:
    """Runs one protocol on a batch of plants (one per subject or sweep variant)."""

    def __init__(
        self,
        plant: Plant,
        controller: Controller,
        supervisor: sup.Supervisor,
        timing: TimingConfig,
        buffer: SampleBuffer,
        *,
        writer: BackgroundWriter | ProcessWriter | None = None,
        clock: SimClock | RealTimeClock | None = None,
        stop_hold_s: float = 0.1,
        progress: ProgressFn | None = None,
        on_event: Callable[[int | None, float, int, str, str], None] | None = None,
    ) -> None:
        self.plant = plant
        self.controller = controller
        self.supervisor = supervisor
        self.timing = timing
        self.buffer = buffer
        self.writer = writer
        self.clock = clock or SimClock()
        self.hold_ticks = int(math.ceil(stop_hold_s * timing.rate_hz))
        self.progress = progress
        self.on_event = on_event
        self.batch = plant.batch
        self._external_stop: tuple[int, str] | None = None

    def request_stop(self, code: int, reason: str) -> None:
        """Stop every plant at the next tick (signal handlers, a failing writer)."""
        if self._external_stop is None:
            self._external_stop = (code, reason)

    def _event(self, b: int | None, t: float, k: int, kind: str, msg: str) -> None:
        if self.writer is not None:
            self.writer.event(b, t, k, kind, msg)
        if self.on_event is not None:
            self.on_event(b, t, k, kind, msg)

    def run(self) -> LoopResult:
        timing = self.timing
        n_ticks = min(timing.n_ticks, self.buffer.capacity)
        dt = 1.0 / timing.rate_hz
        tare_ticks = int(round(timing.tare_s * timing.rate_hz))
        ramp_ticks = max(1, int(round(timing.ramp_s * timing.rate_hz)))
        cue_clock = clock_params(timing)
        batch = self.batch
        sensors = new_sensors(batch)
        commands = new_commands(batch)
        tare = Tare(batch)
        stops: list[Stop | None] = [None] * batch
        stopped = np.zeros(batch, dtype=bool)
        end_tick = np.full(batch, n_ticks)
        sig = self.buffer.data["signals"]
        truth = self.buffer.data.get("truth")
        tim = self.buffer.data.get("timing")
        realtime = self.clock.realtime
        plant, controller, supervisor, clock = self.plant, self.controller, self.supervisor, self.clock
        writer = self.writer
        progress = self.progress
        last_start = 0.0
        lateness = np.zeros(n_ticks) if realtime else None
        if writer is not None:
            writer.inline = not realtime
        gc.collect()
        gc.freeze()
        gc.disable()
        wall0 = time.perf_counter()
        k = 0
        n_stopped = 0
        rt: realtime_mod.Applied | None = None
        try:
            if realtime:
                rt = self._apply_realtime()  # before start(): it checks for fresh frames after itself
                self._record_realtime(rt)
            plant.start()
            clock.start()
            for k in range(n_ticks):
                late = clock.wait(k)
                cycle_k, phase_k = cue_at(k, cue_clock)
                t_start = clock.now_s() if realtime else k * dt
                plant.read(sensors)
                if tare.done:
                    tare.apply(sensors)
                n_bad = supervisor.check(sensors)
                if self._external_stop is not None:
                    code, reason = self._external_stop
                    for b in range(batch):
                        if not stopped[b]:
                            self._stop(b, k, k * dt, code, reason, stops, stopped, end_tick)
                    self._external_stop = None
                    n_stopped = int(stopped.sum())
                if n_bad:
                    for bad in np.flatnonzero(supervisor.codes):
                        b = int(bad)
                        if not stopped[b]:
                            code = int(supervisor.codes[b])
                            reason = sup.describe(code, float(supervisor.detail[b]))
                            self._stop(b, k, k * dt, code, reason, stops, stopped, end_tick)
                    n_stopped = int(stopped.sum())
                if k < tare_ticks:
                    tare.add(sensors)
                    commands[:] = 0.0
                    controller.force_ref[:] = 0.0
                else:
                    if not tare.done:
                        tare.finish()
                        tare.apply(sensors)
                        controller.reset()
                        self._event(None, k * dt, k, "tare", "upright tare done; drive enabled")
                    controller.step(sensors, (k - tare_ticks) / ramp_ticks, commands)
                if n_stopped:
                    commands[stopped] = 0.0
                plant.command(commands)
                supervisor.note(commands)
                record(sig, k, t_start, sensors, commands, controller.force_ref, cycle_k, phase_k)
                if truth is not None:
                    plant.read_truth(truth[:, k, :])
                if tim is not None and realtime:
                    now = clock.now_s()
                    tim[:, k, 0] = t_start - last_start if k else 1.0 / timing.rate_hz
                    tim[:, k, 1] = now - t_start
                    tim[:, k, 2] = late
                    last_start = t_start
                if lateness is not None:
                    lateness[k] = late
                self.buffer.count = k + 1
                if writer is not None and not realtime:
                    writer.drain_if_due()
                if writer is not None and writer.error is not None and self._external_stop is None:
                    self.request_stop(sup.WRITER_FAILED, f"the trial file could not be written ({writer.error})")
                if n_stopped == batch and k + 1 >= end_tick.max():
                    break
                if progress is not None and k % 250 == 0:
                    progress(k, cycle_k, phase_k)
                plant.advance()
        finally:
            wall = time.perf_counter() - wall0
            try:
                plant.safe_stop()
            finally:
                if rt is not None:
                    rt.restore()
                gc.enable()
                gc.unfreeze()
        rows = np.minimum(end_tick, self.buffer.count)
        self.buffer.end[:] = rows
        result = LoopResult(
            rows=rows,
            stops=stops,
            tare_angle_rad=tare.angle_zero_rad.copy(),
            tare_force_n=tare.force_offset_n.copy(),
            wall_s=wall,
        )
        if lateness is not None and k > 0:
            result.timing = timing_summary(lateness[: k + 1], 1.0 / timing.rate_hz)
        return result

    def _apply_realtime(self) -> realtime_mod.Applied:
        """The plant's ``[realtime]`` settings (its ``realtime`` attribute; none: normal
        scheduling) on this thread (``exo_cli.run.realtime``; undone after the run)."""
        cfg = getattr(self.plant, "realtime", None)
        spin_s = getattr(self.clock, "spin_ns", 0) * 1e-9
        if cfg is None:
            return realtime_mod.apply(0, -1, False)
        return realtime_mod.apply(
            cfg.priority, cfg.cpu, cfg.lock_memory, spin_s=spin_s, period_s=1.0 / self.timing.rate_hz
        )

    def _record_realtime(self, rt: realtime_mod.Applied) -> None:
        """What was applied, as ``/timing`` attributes before the first tick; one line for the
        operator if the system refused any of it."""
        if self.writer is not None:
            for b in range(self.batch):
                self.writer.set_group_attrs(b, "timing", rt.attrs())
        msg = rt.message
        if msg is not None:
            where = getattr(self.plant, "source", "")
            line = f"{where}: {msg}" if where else msg
            if self.on_event is not None:
                self.on_event(None, 0.0, 0, "realtime", line)
            else:
                sys.stderr.write(line + "\n")

    def _stop(
        self,
        b: int,
        k: int,
        t: float,
        code: int,
        reason: str,
        stops: list[Stop | None],
        stopped: np.ndarray,
        end_tick: np.ndarray,
    ) -> None:
        """Stop plant ``b`` now: mode 0 at once, and for ``hold_ticks`` more ticks."""
        self.plant.safe_stop(b)
        stopped[b] = True
        stops[b] = Stop(tick=k, time_s=t, code=code, reason=reason)
        end_tick[b] = min(end_tick[b], k + self.hold_ticks + 1)
        self.buffer.end[b] = end_tick[b]
        self._event(b, t, k, sup.KINDS.get(code, "safety-stop"), reason)


def timing_summary(lateness_s: np.ndarray, period_s: float) -> dict[str, float]:
    """Median, p99, p99.9 and max lateness, and how many ticks were later than one period."""
    lat = np.asarray(lateness_s)
    return {
        "lateness_median_s": float(np.median(lat)),
        "lateness_p99_s": float(np.percentile(lat, 99)),
        "lateness_p999_s": float(np.percentile(lat, 99.9)),
        "lateness_max_s": float(lat.max()),
        "late_ticks": int(np.count_nonzero(lat > period_s)),
        "ticks": int(lat.size),
    }


def warm_up() -> None:
    """Load (or compile) every kernel the loop calls, before any file is opened or any motor
    enabled: the first call of a numba function costs 0.3-1 s, which must not land inside the
    1 kHz loop nor leave a just-created trial file unflushed."""
    from exo_cli.control.controller import Controller
    from exo_cli.plant.sim.params import SimParams
    from exo_cli.plant.sim.plant import SimElement, SimPlant
    from exo_cli.protocol.schema import ControllerConfig, MotionConfig, SafetyConfig

    timing = TimingConfig(cycles=1)
    plant = SimPlant([SimElement(SimParams(), MotionConfig(), seed=0, subject_index=0)], timing)
    sensors, commands = new_sensors(1), new_commands(1)
    sig = np.zeros((1, 2, len(SIGNALS)))
    truth = np.zeros((1, 2, 7))
    plant.read(sensors)
    tare = Tare(1)
    tare.add(sensors)
    tare.finish()
    tare.apply(sensors)
    sup.Supervisor([SafetyConfig()], timing.rate_hz).check(sensors)
    controller = Controller([ControllerConfig()], [SafetyConfig()], timing.rate_hz)
    controller.step(sensors, 0.0, commands)
    plant.command(commands)
    sup.Supervisor([SafetyConfig()], timing.rate_hz).note(commands)
    cue_at(0, clock_params(timing))
    record(sig, 0, 0.0, sensors, commands, controller.force_ref, 0, 0)
    plant.read_truth(truth[:, 0, :])
    plant.advance()
