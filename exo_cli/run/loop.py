"""The control loop, the same for the simulated plant and the rig.

Per tick: wait for the tick (rig: absolute deadline), read the latest sensor sample, apply the
tare, let the supervisor check it, step the controller (or hold mode 0 during the tare and
after a stop), send the command, record the row into the preallocated buffer, and let the plant
advance. No h5py, no allocation, no imports in the tick; the writer thread does the file.

The buffer is a ring shared with the writer (:class:`~exo_cli.trial.writer.SampleBuffer`): row
``k`` goes to slot ``k % capacity``, and the loop never records a row whose slot still holds
one the writer has not flushed. A real-time loop that would (the writer has stopped writing)
stops the motor as for any other writer failure, early enough that the stop's own rows still
fit; the simulated plant's loop, which runs faster than real time, waits for the writer instead.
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
from exo_cli.control.kernel import R_LAW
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
from exo_cli.run.batch_sink import BatchSink
from exo_cli.run.clock import RealTimeClock, SimClock
from exo_cli.run.cues import CueSpeaker, clock_params, cue_at, rest_at
from exo_cli.run.lateness import LatenessStats
from exo_cli.run.tare import Rezero, Tare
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
        record_row(sig[b], k, t, sensors[b], commands[b], force_ref[b], cycle, phase)


@nb.njit(cache=True)
def record_row(
    rows: np.ndarray,
    k: int,
    t: float,
    sensors: np.ndarray,
    commands: np.ndarray,
    force_ref: float,
    cycle: int,
    phase: int,
) -> None:
    """:func:`record` of one plant: row ``k`` of its ``rows`` from its sensors, commands and force
    reference (indexed in place: a row's view would cost two reference counts a tick)."""
    rows[k, 0] = t
    rows[k, 1] = sensors[S_TRUNK_ANGLE]
    rows[k, 2] = sensors[S_TRUNK_VELOCITY]
    rows[k, 3] = sensors[S_TRUNK_ACCELERATION]
    rows[k, 4] = force_ref
    rows[k, 5] = sensors[S_FORCE]
    rows[k, 6] = sensors[S_MOTOR_CURRENT]
    rows[k, 7] = sensors[S_MOTOR_VELOCITY]
    mode = commands[C_MODE]
    rows[k, 8] = commands[C_VELOCITY_REF] if mode == MODE_VELOCITY else 0.0
    rows[k, 9] = commands[C_CURRENT_REF] if mode == MODE_CURRENT else 0.0
    rows[k, 10] = cycle
    rows[k, 11] = phase
    rows[k, 12] = mode
    rows[k, 13] = sensors[S_MOTOR_POSITION]
    rows[k, 14] = math.nan  # force_ref_law: unknown unless record_law fills it


@nb.njit(cache=True)
def record_law(sig: np.ndarray, k: int, r: np.ndarray, force_ref: np.ndarray) -> None:
    """``force_ref_law`` of row ``k`` (after :func:`record`): the controller's law before the
    minimum tension (``control.kernel.R_LAW``); 0 where the reference was held at 0 (tare, rests,
    an MVC protocol: the controller did not run, or ran ramped to 0 and so did its law)."""
    for b in range(sig.shape[0]):
        record_law_row(sig[b], k, r[b], force_ref[b])


@nb.njit(cache=True)
def record_law_row(rows: np.ndarray, k: int, r: np.ndarray, force_ref: float) -> None:
    """:func:`record_law` of one plant (row ``k`` of its ``rows``)."""
    rows[k, 14] = r[R_LAW] if force_ref != 0.0 else 0.0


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
    #: the load-cell re-zeros of the rests: (time s, tick, new offset N, change N, upright angle
    #: rad), the arrays one value per plant
    rezeros: list[tuple[float, int, np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)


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
        writer: BackgroundWriter | ProcessWriter | BatchSink | None = None,
        clock: SimClock | RealTimeClock | None = None,
        stop_hold_s: float = 0.1,
        progress: ProgressFn | None = None,
        on_event: Callable[[int | None, float, int, str, str], None] | None = None,
        cues: CueSpeaker | None = None,
        drive_enabled: bool = True,
    ) -> None:
        self.plant = plant
        #: False (a protocol of kind "mvc", design/emg.md): the drive is never enabled, every tick
        #: commands mode 0 and records a zero reference, whatever the controller computes
        self.drive_enabled = drive_enabled
        self.controller = controller
        self.supervisor = supervisor
        self.timing = timing
        self.buffer = buffer
        self.writer = writer
        self.clock = clock or SimClock()
        self.hold_ticks = int(math.ceil(stop_hold_s * timing.rate_hz))
        self.progress = progress
        self.on_event = on_event
        #: tells the subject the protocol's cues as their ticks come (a real-time run)
        self.cues = cues
        self.batch = plant.batch
        self._external_stop: tuple[int, str] | None = None
        self._ring_failed = False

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
        # without a writer nothing frees the ring: a buffer as long as the trial (sweeps)
        n_ticks = timing.n_ticks if self.writer is not None else min(timing.n_ticks, self.buffer.capacity)
        dt = 1.0 / timing.rate_hz
        tare_ticks = int(round(timing.tare_s * timing.rate_hz))
        ramp_ticks = max(1, int(round(timing.ramp_s * timing.rate_hz)))
        cue_clock = clock_params(timing)
        self.controller.use_timing(timing)  # a prescribed (bench) reference runs on the protocol clock
        rests = timing.has_rests
        rest_plan = RestPlan(timing)
        rezero = Rezero(self.batch)
        rezeros: list[tuple[float, int, np.ndarray, np.ndarray, np.ndarray]] = []
        rest_stage = 0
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
        prefetch = plant.prefetch  # the clock calls it as it wakes, before the deadline
        cues = self.cues
        drive_enabled = self.drive_enabled
        writer = self.writer
        progress = self.progress
        last_start = 0.0
        lateness = LatenessStats(1.0 / timing.rate_hz) if realtime else None
        cap = self.buffer.capacity
        # the rows of a stop (hold_ticks of mode 0) must fit in the ring after the writer fails
        reserve = self.hold_ticks + 2
        room = self.buffer.room() - reserve if writer is not None else n_ticks
        if writer is not None:
            writer.inline = not realtime
        # on the wall clock: in real time, or a simulation paced to it (--realtime)
        paced = realtime or bool(getattr(clock, "wall_time", False))
        fast = self._fast_path(paced, sensors, commands)
        skip_to = 0  # ticks below it were run by the compiled block (exo_cli.run.sim_block)
        # a writer that counts the ticks between two looks at its error (the rig's writer process)
        check_every = int(getattr(writer, "check_every_ticks", 0) or n_ticks + 1)
        ticks_run = getattr(writer, "ticks_run", None)
        if paced:
            gc.collect()  # a clean heap before a paced loop (design/engineering-notes.md); an unpaced
            # one only needs the collector off (a full collection with numba loaded: 40-70 ms)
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
            if writer is not None and not realtime:
                writer.drain_now()  # the files say they are fresh as the loop starts
            for k in range(n_ticks):
                if k < skip_to:
                    continue
                if k >= room:
                    room = self._room(k, reserve, realtime)
                    if k >= room:  # the writer is stuck and the stop's rows are recorded
                        break
                if fast is not None and self._external_stop is None:
                    # the plain ticks up to the next progress report, in one compiled call
                    k_end = min(n_ticks, room, -(-k // 250) * 250 + 1, k + check_every)
                    nxt, all_stopped, added = fast(k, k_end, tare, stopped, n_stopped, int(end_tick.max()))
                    tare.n += added
                    if nxt > k:
                        self.buffer.count = nxt
                        if nxt - 1 >= tare_ticks:
                            rest_stage = 0
                        if writer is not None:
                            if ticks_run is not None:
                                ticks_run(nxt - k)
                            writer.drain_if_due()
                            if writer.error is not None and self._external_stop is None:
                                self.request_stop(
                                    sup.WRITER_FAILED, f"the trial file could not be written ({writer.error})"
                                )
                        if all_stopped:
                            break
                        if progress is not None and (nxt - 1) % 250 == 0:
                            progress(nxt - 1, *cue_at(nxt - 1, cue_clock))
                        skip_to = nxt
                        continue
                slot = k % cap
                late = clock.wait(k, prefetch)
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
                    n_stopped = self._stop_flagged(k, k * dt, stops, stopped, end_tick)
                rest_j, rest_w = rest_at(k, cue_clock) if rests else (-1, 0.0)
                if k < tare_ticks:
                    tare.add(sensors)
                    commands[:] = 0.0
                    controller.force_ref[:] = 0.0
                elif rest_j >= 0:
                    # a standing rest between blocks: ramp down, drive disabled, re-zero, ramp in
                    stage, ramp = rest_plan.stage(rest_w)
                    if stage != rest_stage:
                        self._rest_event(rest_plan, stage, rest_j, k, k * dt, tare, rezero, rezeros)
                        if stage == RestPlan.RAMP_IN:
                            controller.reset()
                        rest_stage = stage
                    if stage == RestPlan.PAYOUT:
                        controller.pay_out(RestPlan.PAYOUT_M_S, commands)
                    elif stage in (RestPlan.DISABLED, RestPlan.REZERO):
                        if stage == RestPlan.REZERO:
                            rezero.add(sensors)
                        commands[:] = 0.0
                        controller.force_ref[:] = 0.0
                    else:
                        controller.step(sensors, ramp, commands, k * dt)
                else:
                    rest_stage = 0
                    if not tare.done:
                        tare.finish()
                        tare.apply(sensors)
                        # this tick was checked on the raw readings, the next is on the tared ones
                        supervisor.rezeroed(tare.force_offset_n, tare.angle_zero_rad)
                        controller.reset()
                        # a subject who moved or was not upright gives a wrong zero: no enable
                        if supervisor.check_tare(tare.angle_zero_rad, tare.angle_range_rad):
                            n_stopped = self._stop_flagged(k, k * dt, stops, stopped, end_tick)
                            supervisor.codes[:] = sup.OK
                        self._event(
                            None,
                            k * dt,
                            k,
                            "tare",
                            "upright tare done; drive enabled"
                            if self.drive_enabled
                            else "upright tare done; the drive stays disabled (MVC protocol)",
                        )
                    controller.step(sensors, (k - tare_ticks) / ramp_ticks, commands, k * dt)
                if not drive_enabled:
                    commands[:] = 0.0
                    controller.force_ref[:] = 0.0
                if n_stopped:
                    commands[stopped] = 0.0
                plant.command(commands)
                if cues is not None:
                    cues.tick(k)
                supervisor.note(commands)
                record(sig, slot, t_start, sensors, commands, controller.force_ref, cycle_k, phase_k)
                record_law(sig, slot, controller.r, controller.force_ref)
                if truth is not None:
                    plant.read_truth(truth[:, slot, :])
                if tim is not None and realtime:
                    now = clock.now_s()
                    tim[:, slot, 0] = t_start - last_start if k else 1.0 / timing.rate_hz
                    tim[:, slot, 1] = now - t_start
                    tim[:, slot, 2] = late
                    tim[:, slot, 3] = clock.early_s
                    last_start = t_start
                if lateness is not None:
                    lateness.add(late)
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
            tare_force_n=tare.first_force_offset_n.copy(),
            wall_s=wall,
            rezeros=rezeros,
        )
        if lateness is not None and lateness.ticks > 1:
            result.timing = lateness.summary()
        return result

    def _fast_path(
        self, paced: bool, sensors: np.ndarray, commands: np.ndarray
    ) -> Callable[[int, int, Tare, np.ndarray, int, int], tuple[int, bool, int]] | None:
        """The compiled block of plain ticks (:mod:`exo_cli.run.sim_block`) for this run, or None
        where every tick must run here: on the wall clock (in real time, or paced to it by
        ``--realtime``: each tick waits for its moment, which a block of ticks would skip), with
        cues, on a plant whose kernel arrays it does not know (the rig, injected faults)."""
        from exo_cli.run import sim_block

        arrays = getattr(self.plant, "kernel_arrays", None)
        plant_arrays = arrays() if arrays is not None else None
        if paced or self.cues is not None or plant_arrays is None or not sim_block.ENABLED:
            return None

        timing = self.timing
        dt = 1.0 / timing.rate_hz
        tare_ticks = int(round(timing.tare_s * timing.rate_hz))
        ramp_ticks = max(1, int(round(timing.ramp_s * timing.rate_hz)))
        cue_clock = clock_params(timing)
        sv, ctl = self.supervisor, self.controller
        sv_arrays = (sv.lim, sv.v, sv.detail, sv.codes)
        sig = self.buffer.data["signals"]
        truth = self.buffer.data.get("truth")
        has_truth = truth is not None
        truth_arr = truth if truth is not None else np.zeros((self.batch, 1, 7))
        cap = self.buffer.capacity
        enabled = bool(getattr(self, "drive_enabled", True))

        def run(
            k0: int, k1: int, tare: Tare, stopped: np.ndarray, n_stopped: int, end_max: int
        ) -> tuple[int, bool, int]:
            tare_arrays = (
                tare.sum_angle,
                tare.sum_force,
                tare.angle_min_rad,
                tare.angle_max_rad,
                tare.angle_zero_rad,
                tare.force_offset_n,
            )
            ctl_arrays = (ctl.q, ctl.r, ctl.force_ref, ctl.ref)
            nxt, status, added = sim_block.run_ticks(
                k0, k1, dt, tare_ticks, ramp_ticks, tare.done, enabled, timing.has_rests, cue_clock, cap,
                plant_arrays, sensors, commands, tare_arrays, sv_arrays, ctl_arrays, stopped, n_stopped,
                end_max, sig, has_truth, truth_arr,
            )  # fmt: skip
            return int(nxt), int(status) == sim_block.ALL_STOPPED, int(added)

        return run

    def _rest_event(
        self,
        plan: RestPlan,
        stage: int,
        j: int,
        k: int,
        t: float,
        tare: Tare,
        rezero: Rezero,
        rezeros: list[tuple[float, int, np.ndarray, np.ndarray, np.ndarray]],
    ) -> None:
        """Announce a rest's stages in /events; at the end of its window, re-zero the load cell."""
        n = plan.n_rests
        if stage == RestPlan.RAMP_DOWN:
            self._event(None, t, k, "rest", f"rest {j + 1}/{n}: the force ramps down for the load-cell re-zero")
        elif stage == RestPlan.PAYOUT:
            mm = 1e3 * RestPlan.PAYOUT_M
            self._event(None, t, k, "rest", f"rest {j + 1}/{n}: paying out {mm:g} mm of cable to unload it")
        elif stage == RestPlan.DISABLED:
            self._event(None, t, k, "rest", f"rest {j + 1}/{n}: drive disabled, standing")
        elif stage == RestPlan.RAMP_IN:
            change, angle = rezero.finish(tare)
            self.supervisor.rezeroed(change, np.zeros(self.batch))  # the next tick reads on the new zero
            rezeros.append((t, k, tare.force_offset_n.copy(), change, angle))
            for b in range(self.batch):
                self._event(
                    b,
                    t,
                    k,
                    "tare",
                    f"rest {j + 1}/{n}: load cell re-zeroed, offset {tare.force_offset_n[b]:.2f} N "
                    f"({change[b]:+.2f} N); drive enabled",
                )

    def _room(self, k: int, reserve: int, realtime: bool) -> int:
        """Row ``k`` reached the ring's limit: the new limit (rows below it may be recorded).

        Normally ``reserve`` rows short of the ring's end. The simulated plant's loop lets the
        writer catch up; a real-time loop, or a writer that cannot, stops the motor
        (WRITER_FAILED) and may then use the reserve for the stop's rows, never more."""
        writer = self.writer
        assert writer is not None
        room = self.buffer.room() - reserve
        if k < room:
            return room
        if self._ring_failed:
            return self.buffer.room()
        if not realtime and writer.error is None and writer.make_room(k + reserve, timeout_s=30.0):
            return self.buffer.room() - reserve
        self._ring_failed = True
        behind_s = (k - self.buffer.consumed) / self.timing.rate_hz
        why = writer.error or f"the writer is {behind_s:.1f} s behind and the sample buffer is full"
        self.request_stop(sup.WRITER_FAILED, f"the trial file could not be written ({why})")
        return self.buffer.room()

    def _apply_realtime(self) -> realtime_mod.Applied:
        """The plant's ``[realtime]`` settings (its ``realtime`` attribute; none: normal
        scheduling) on this thread (``exo_cli.run.realtime``; undone after the run)."""
        cfg = getattr(self.plant, "realtime", None)
        spin_s = getattr(self.clock, "spin_ns", 0) * 1e-9
        if cfg is None:
            return realtime_mod.apply(0, -1, False)
        return realtime_mod.apply(
            cfg.priority,
            cfg.cpu,
            cfg.lock_memory,
            spin_s=spin_s,
            period_s=1.0 / self.timing.rate_hz,
            cpu_dma_latency_us=cfg.cpu_dma_latency_us,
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

    def _stop_flagged(
        self, k: int, t: float, stops: list[Stop | None], stopped: np.ndarray, end_tick: np.ndarray
    ) -> int:
        """Stop every plant the supervisor flagged (its ``codes``) that is not stopped yet, each
        with its reason; returns how many plants are stopped now."""
        sv = self.supervisor
        for bad in np.flatnonzero(sv.codes):
            b = int(bad)
            if not stopped[b]:
                code = int(sv.codes[b])
                reason = sup.describe(code, float(sv.detail[b]))
                detail = self.plant.stop_detail(b)  # the drive's own words (design/drives.md: EMCY)
                self._stop(b, k, t, code, f"{reason}: {detail}" if detail else reason, stops, stopped, end_tick)
        return int(stopped.sum())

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


class RestPlan:
    """The stages of a standing rest (``timing.rest_s``) by the time since it began: the force
    reference ramps down over ``ramp_s``; the motor pays out :data:`PAYOUT_M` of cable at
    :data:`PAYOUT_M_S` (velocity mode, bounded by time), so that the cable is truly unloaded
    (with the drive merely disabled, the motor's friction holds a newton or two in the cable for
    many seconds, and the re-zero would take that tension for zero drift); the drive is disabled
    (mode 0) and the cable left to settle; the load cell is re-zeroed over the last ``tare_s``
    before the ramp-in; the reference ramps back in over ``ramp_s`` (the loop takes the slack
    up again as after the first tare), ending as the next block's first cue comes. The
    supervisor checks every tick throughout."""

    RAMP_DOWN, PAYOUT, DISABLED, REZERO, RAMP_IN = 1, 2, 3, 4, 5
    #: cable paid out before the re-zero (m) and its speed (m/s): a few mm of slack, more than
    #: the interface compresses at the slack guard's force, at a twentieth of the cable speed limit
    PAYOUT_M = 0.005
    PAYOUT_M_S = 0.01

    def __init__(self, timing: TimingConfig) -> None:
        self.n_rests = timing.n_rests
        self.ramp_s = max(timing.ramp_s, 1.0 / timing.rate_hz)
        self.payout_to_s = self.ramp_s + self.PAYOUT_M / self.PAYOUT_M_S
        self.rezero_from_s = timing.rest_s - timing.ramp_s - timing.tare_s
        self.ramp_in_from_s = timing.rest_s - timing.ramp_s

    def stage(self, w: float) -> tuple[int, float]:
        """(stage, force ramp in [0, 1]) at ``w`` s into the rest."""
        if w < self.ramp_s:
            return self.RAMP_DOWN, 1.0 - w / self.ramp_s
        if w < self.payout_to_s:
            return self.PAYOUT, 0.0
        if w < self.rezero_from_s:
            return self.DISABLED, 0.0
        if w < self.ramp_in_from_s:
            return self.REZERO, 0.0
        return self.RAMP_IN, min((w - self.ramp_in_from_s) / self.ramp_s, 1.0)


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
    rest_at(0, clock_params(timing))
    record(sig, 0, 0.0, sensors, commands, controller.force_ref, 0, 0)
    record_law(sig, 0, controller.r, controller.force_ref)
    plant.read_truth(truth[:, 0, :])
    plant.advance()
