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

from typing import Any

import numba as nb
import numpy as np

from exo_cli.control import kernel as CK
from exo_cli.plant.base import S_FORCE, S_TRUNK_ANGLE
from exo_cli.plant.sim import kernel as PK
from exo_cli.run.cues import cue_at, rest_at
from exo_cli.run.tare import _apply as tare_apply
from exo_cli.safety import supervisor as SV

#: False: every tick through the loop's Python path (tests compare the two paths)
ENABLED = True

#: :func:`run_ticks` ran every tick it was given
DONE = 0
#: it stopped before tick ``k``, which needs the loop (the loop runs it, then calls again)
NEEDS_LOOP = 1
#: every plant has stopped and tick ``k`` - 1 was the last one the trial needs
ALL_STOPPED = 2


def record_fn() -> Any:
    """The loop's row recorder (imported here, not at the top: the loop imports this module)."""
    from exo_cli.run.loop import record

    return record


_record: Any = record_fn()


def record_law_fn() -> Any:
    """The loop's force_ref_law recorder (C1, issue #27: trial-format.md's force_ref_law)."""
    from exo_cli.run.loop import record_law

    return record_law


_record_law: Any = record_law_fn()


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
    plant: tuple[
        np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray
    ],
    sensors: np.ndarray,
    commands: np.ndarray,
    tare: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    sv: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    ctl: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    stopped: np.ndarray,
    n_stopped: int,
    end_max: int,
    sig: np.ndarray,
    has_truth: bool,
    truth: np.ndarray,
) -> tuple[int, int, int]:
    """Ticks ``k0`` up to ``k1`` (exclusive) of the loop, exactly as
    :meth:`~exo_cli.run.loop.ControlLoop.run` runs them. Returns (next tick, status, tare
    samples added): status :data:`DONE`, :data:`NEEDS_LOOP` (tick ``next`` is not plain) or
    :data:`ALL_STOPPED`."""
    p, x, queue, starts, peaks, bends, keys, hist, rec = plant
    sum_angle, sum_force, angle_min, angle_max, angle_zero, force_offset = tare
    lim, v, detail, codes, v_save = sv
    q, r, force_ref, ref = ctl
    batch = sensors.shape[0]
    added = 0
    for k in range(k0, k1):
        if not tare_done and k >= tare_ticks:
            return k, NEEDS_LOOP, added  # the tare ends here
        if rests and k >= tare_ticks:
            rest_j, _ = rest_at(k, cue_clock)
            if rest_j >= 0:
                return k, NEEDS_LOOP, added
        slot = k % cap
        cycle_k, phase_k = cue_at(k, cue_clock)
        t_start = k * dt
        PK.read_sensors(p, x, starts, peaks, keys, hist, sensors, rec)
        if tare_done:
            tare_apply(sensors, angle_zero, force_offset)
        v_save[:, :] = v
        n_bad = SV.check(lim, v, sensors, detail, codes)
        if n_bad:
            fresh = False
            for b in range(batch):
                if codes[b] != SV.OK and not stopped[b]:
                    fresh = True
            if fresh:  # a plant to stop: the loop runs this tick, from the state before its check
                v[:, :] = v_save
                return k, NEEDS_LOOP, added
        if k < tare_ticks:
            for b in range(batch):
                angle = sensors[b, S_TRUNK_ANGLE]
                sum_angle[b] += angle
                sum_force[b] += sensors[b, S_FORCE]
                angle_min[b] = min(angle_min[b], angle)
                angle_max[b] = max(angle_max[b], angle)
            added += 1
            commands[:, :] = 0.0
            force_ref[:] = 0.0
        else:
            CK.step(q, r, sensors, (k - tare_ticks) / ramp_ticks, commands, force_ref, k * dt, ref)
        if not drive_enabled:
            commands[:, :] = 0.0
            force_ref[:] = 0.0
        if n_stopped:
            for b in range(batch):
                if stopped[b]:
                    commands[b, :] = 0.0
        PK.push_command(x, queue, commands)
        SV.note_commands(v, commands)
        _record(sig, slot, t_start, sensors, commands, force_ref, cycle_k, phase_k)
        _record_law(sig, slot, r, force_ref)
        if has_truth:
            PK.read_truth(p, x, starts, peaks, truth[:, slot, :], rec)
        if n_stopped == batch and k + 1 >= end_max:
            return k + 1, ALL_STOPPED, added
        PK.advance(p, x, queue, starts, peaks, bends, keys, hist, rec)
    return k1, DONE, added
