"""Many ticks of the simulated trial in one compiled call.

The control loop (:mod:`exo_cli.run.loop`) runs a tick as a dozen calls of compiled functions
(read the plant, tare, supervisor, controller, command, record, advance); from Python each call
costs about a microsecond whatever the batch, which for one simulated subject was three times
the physics itself. On the simulated plant, with no injected fault and not in real time, the
loop hands the *plain* ticks to :func:`run_ticks`, which calls the very same compiled functions
in the very same order, so a trial is the same to the last bit whichever path ran a tick.

A tick is plain when nothing in it needs Python: not the tick that ends the upright tare, not a
standing rest, no supervisor finding on a plant still running. :func:`run_ticks` stops before
such a tick, with the supervisor's state as it was before the tick's check, and the loop runs
that tick itself; it also stops when every plant has stopped and held its stop long enough (the
loop then ends the trial).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from exo_cli.control import kernel as CK
from exo_cli.plant.base import S_FORCE, S_TRUNK_ANGLE
from exo_cli.plant.sim import kernel as PK
from exo_cli.run.cues import cue_at, rest_at
from exo_cli.run.loop import record_law_row, record_row
from exo_cli.run.tare import apply_one as tare_apply_one
from exo_cli.safety import supervisor as SV

#: False: every tick through the loop's Python path (tests compare the two paths)
ENABLED = True

#: the arrays :func:`run_ticks` takes, each indexed by plant first: the plant's (parameters,
#: state, command queue, cycle starts, peaks, bends, noise keys, sensor history, records), the
#: tare's sums and extremes, the supervisor's and the controller's
PlantArrays = tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray
]
TareArrays = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
SupervisorArrays = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
ControllerArrays = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]

#: the most ticks a plant runs before the next plant's (:func:`run_ticks`): the plants that ran
#: past a supervisor finding are sent back at most this far
SPAN_TICKS = 128
#: the first span of a call (the loop calls again from a finding: the next is often near)
FIRST_SPAN_TICKS = 8

#: :func:`run_ticks` ran every tick it was given
DONE = 0
#: it stopped before tick ``k``, which needs the loop (the loop runs it, then calls again)
NEEDS_LOOP = 1
#: every plant has stopped and tick ``k`` - 1 was the last one the trial needs
ALL_STOPPED = 2


@nb.njit(cache=True)
def run_ticks(
    k0: int,
    k1: int,
    dt: float,
    tare_ticks: int,
    ramp_ticks: int,
    tare_done: bool,
    drive_enabled: bool,
    rests: bool,
    cue_clock: np.ndarray,
    cap: int,
    plant: PlantArrays,
    sensors: np.ndarray,
    commands: np.ndarray,
    tare: TareArrays,
    sv: SupervisorArrays,
    ctl: ControllerArrays,
    stopped: np.ndarray,
    n_stopped: int,
    end_max: int,
    sig: np.ndarray,
    has_truth: bool,
    truth: np.ndarray,
) -> tuple[int, int, int]:
    """Ticks ``k0`` up to ``k1`` (exclusive) of the loop, exactly as
    :meth:`~exo_cli.run.loop.ControlLoop.run` runs them, plant by plant. Returns (next tick,
    status, tare samples added): status :data:`DONE`, :data:`NEEDS_LOOP` (tick ``next`` is not
    plain) or :data:`ALL_STOPPED`."""
    batch = sensors.shape[0]
    # the ticks every plant shares: the block ends before the tare's end or a rest, or (every
    # plant stopped) after the last tick the trial needs
    k_end = k1
    status = DONE
    for k in range(k0, k1):
        if (not tare_done and k >= tare_ticks) or (rests and k >= tare_ticks and rest_at(k, cue_clock)[0] >= 0):
            k_end = k
            status = NEEDS_LOOP
            break
    if n_stopped == batch and max(k0 + 1, end_max) <= k_end:
        k_end = max(k0 + 1, end_max)
        status = ALL_STOPPED
    if k_end <= k0:
        return k0, status, 0
    cycle = np.empty(k_end - k0, dtype=np.int64)
    phase = np.empty(k_end - k0, dtype=np.int64)
    for k in range(k0, k_end):
        cycle[k - k0], phase[k - k0] = cue_at(k, cue_clock)
    live = (
        plant[1], plant[2], plant[7], sensors, commands, tare[0], tare[1], tare[2], tare[3],
        sv[1], sv[2], sv[3], ctl[1], ctl[2],
    )  # fmt: skip
    saved = _room(live)
    given = np.empty(batch, dtype=np.int64)
    over = np.zeros(batch, dtype=np.bool_)
    # plant by plant over spans of ticks: a plant's state stays in cache for a span, and a fresh
    # supervisor finding sends back at most one span of the plants that ran past it. The spans
    # double from FIRST_SPAN_TICKS up to SPAN_TICKS: the loop calls again from a finding, and findings
    # come in clusters (a gain that destabilises many plants at one phase of the cycle), where
    # each would otherwise send half the batch back a whole span
    s = k0
    span = FIRST_SPAN_TICKS
    while s < k_end:
        e = min(s + span, k_end)
        last_status = status if e == k_end else DONE
        limit = e
        for b in range(batch):
            _copy_rows(saved, live, b)
            given[b] = limit
            over[b] = False
            reached = _run_plant(
                b, s, limit, last_status, dt, tare_ticks, ramp_ticks, tare_done, drive_enabled, cap,
                cycle[s - k0 :], phase[s - k0 :], plant, sensors, commands, tare, sv, ctl, stopped[b], sig,
                has_truth, truth,
            )  # fmt: skip
            if reached < limit:
                over[b] = True
                limit = reached
        if limit < e:
            # a fresh supervisor finding at tick ``limit`` of some plant: the plants that ran past
            # it (those before it in this span) and those that found one, back to the span's start
            # and on to that tick only; the others are there already. The loop runs the tick, from
            # the supervisor's state before its check.
            for b in range(batch):
                if over[b] or given[b] > limit:
                    _copy_rows(live, saved, b)
                    # int(): the bare constant would type as a literal, a second compilation
                    # of _run_plant of its own (about 1 s from a clean cache)
                    _run_plant(
                        b, s, limit, int(NEEDS_LOOP), dt, tare_ticks, ramp_ticks, tare_done, drive_enabled,
                        cap, cycle[s - k0 :], phase[s - k0 :], plant, sensors, commands, tare, sv, ctl, stopped[b],
                        sig, has_truth, truth,
                    )  # fmt: skip
            return limit, NEEDS_LOOP, max(0, min(limit, tare_ticks) - k0)
        s = e
        span = min(2 * span, SPAN_TICKS)
    return k_end, status, max(0, min(k_end, tare_ticks) - k0)


#: the arrays a block changes besides the recorded rows, every one indexed by plant first: the
#: plant's state, command queue and sensor history, sensors, commands, the tare's sums and extremes, the
#: supervisor's state, findings and codes, the controller's state and force reference
Rows = tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
]  # fmt: skip


@nb.njit(cache=True)
def _room(live: Rows) -> Rows:
    """Room for one saved state per plant, shaped as ``live`` (not filled: :func:`run_ticks` saves
    each plant's rows with :func:`_copy_rows` before its span, and puts back only those)."""
    return (
        np.empty_like(live[0]), np.empty_like(live[1]), np.empty_like(live[2]), np.empty_like(live[3]),
        np.empty_like(live[4]), np.empty_like(live[5]), np.empty_like(live[6]), np.empty_like(live[7]),
        np.empty_like(live[8]), np.empty_like(live[9]), np.empty_like(live[10]), np.empty_like(live[11]),
        np.empty_like(live[12]), np.empty_like(live[13]),
    )  # fmt: skip


@nb.njit(cache=True)
def _copy_rows(dst: Rows, src: Rows, b: int) -> None:
    """Plant ``b``'s rows of ``src`` into ``dst``: the live arrays saved before a span
    (:func:`run_ticks`), or put back after a supervisor finding."""
    _copy_row(dst[0], src[0], b)
    _copy_row(dst[1], src[1], b)
    _copy_row(dst[2], src[2], b)
    _copy_row(dst[3], src[3], b)
    _copy_row(dst[4], src[4], b)
    _copy_row(dst[5], src[5], b)
    _copy_row(dst[6], src[6], b)
    _copy_row(dst[7], src[7], b)
    _copy_row(dst[8], src[8], b)
    _copy_row(dst[9], src[9], b)
    _copy_row(dst[10], src[10], b)
    _copy_row(dst[11], src[11], b)
    _copy_row(dst[12], src[12], b)
    _copy_row(dst[13], src[13], b)


@nb.njit(cache=True)
def _copy_row(dst: np.ndarray, src: np.ndarray, b: int) -> None:
    """Row ``b`` (the first index) of ``src`` into ``dst``, element by element: arrays of one
    shape, C-contiguous. (``dst[b] = src[b]`` compiles numba's broadcasting assignment and its
    error messages once per array type: 2 s of a clean cache's 20.)"""
    d = dst.reshape(dst.shape[0], -1)
    s = src.reshape(src.shape[0], -1)
    for j in range(d.shape[1]):
        d[b, j] = s[b, j]


@nb.njit(cache=True)
def _run_plant(
    b: int,
    k0: int,
    k1: int,
    status: int,
    dt: float,
    tare_ticks: int,
    ramp_ticks: int,
    tare_done: bool,
    drive_enabled: bool,
    cap: int,
    cycle: np.ndarray,
    phase: np.ndarray,
    plant: PlantArrays,
    sensors: np.ndarray,
    commands: np.ndarray,
    tare: TareArrays,
    sv: SupervisorArrays,
    ctl: ControllerArrays,
    stopped: bool,
    sig: np.ndarray,
    has_truth: bool,
    truth: np.ndarray,
) -> int:
    """Ticks ``k0`` up to ``k1`` of plant ``b``: the loop's tick, the same calls in the same
    order on its rows. Returns ``k1``, or the tick of a fresh supervisor finding (not run: the
    loop stops the plant there). ``status`` :data:`ALL_STOPPED`: the last tick ends the trial
    (not advanced, as the loop does not)."""
    p, x, queue, starts, peaks, bends, keys, hist, rec = plant
    sum_angle, sum_force, angle_min, angle_max, angle_zero, force_offset = tare
    lim, v, detail, codes = sv
    q, r, force_ref, ref = ctl
    pb, xb, queue_b, starts_b, peaks_b, bends_b, key, hist_b, rec_b = (
        p[b], x[b], queue[b], starts[b], peaks[b], bends[b], keys[b], hist[b], rec[b]
    )  # fmt: skip
    sens, cmd, lim_b, v_b, q_b, r_b, ref_b, sig_b = (
        sensors[b], commands[b], lim[b], v[b], q[b], r[b], ref[b], sig[b]
    )  # fmt: skip
    zero, offset = angle_zero[b], force_offset[b]
    last = k1 - 1 if status == ALL_STOPPED else k1
    consts = PK.advance_constants(pb)  # the same every tick
    for k in range(k0, k1):
        PK.read_sensors_one(pb, xb, starts_b, peaks_b, key, hist_b, sens, rec_b)
        if tare_done:
            tare_apply_one(sens, zero, offset)
        code, val = SV.check_one(lim_b, v_b, sens)
        codes[b] = code
        detail[b] = val
        if code != SV.OK and not stopped:
            return k  # a plant to stop: the loop runs this tick
        if k < tare_ticks:
            angle = sens[S_TRUNK_ANGLE]
            sum_angle[b] += angle
            sum_force[b] += sens[S_FORCE]
            angle_min[b] = min(angle_min[b], angle)
            angle_max[b] = max(angle_max[b], angle)
            _zero(cmd)
            f = 0.0
        else:
            f = CK.step_one(q_b, r_b, sens, (k - tare_ticks) / ramp_ticks, cmd, k * dt, ref_b)
        if not drive_enabled:
            _zero(cmd)
            f = 0.0
        if stopped:
            _zero(cmd)
        force_ref[b] = f
        PK.push_command_one(xb, queue_b, cmd)
        SV.note_command_one(v_b, cmd)
        slot = k % cap
        record_row(sig_b, slot, k * dt, sens, cmd, f, cycle[k - k0], phase[k - k0])
        record_law_row(sig_b, slot, r_b, f)
        if has_truth:
            PK.read_truth_one(pb, xb, starts_b, peaks_b, truth[b, slot], rec_b)
        if k < last:
            PK.advance_tick(pb, consts, xb, queue_b, starts_b, peaks_b, bends_b, key, hist_b, rec_b)
    return k1


@nb.njit(cache=True, inline="always")
def _zero(commands: np.ndarray) -> None:
    """Mode 0 and no reference: one plant's command row of zeros (element by element)."""
    for c in range(commands.shape[0]):
        commands[c] = 0.0
