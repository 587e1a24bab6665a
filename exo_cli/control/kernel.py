"""Compiled controller step for a batch (one row per plant).

The same code drives one rig at 1 kHz and a thousand simulated plants in a sweep. Inputs are the
sensor rows of :mod:`exo_cli.plant.base`, outputs the drive commands and the force reference.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from exo_cli.control.reference import F_KIND, KIND_IMPEDANCE, reference_at
from exo_cli.plant.base import (
    C_CURRENT_REF,
    C_MODE,
    C_VELOCITY_REF,
    S_FORCE,
    S_TRUNK_ACCELERATION,
    S_TRUNK_ANGLE,
    S_TRUNK_VELOCITY,
)

# --- parameter columns ----------------------------------------------------------------------
# fmt: off
(
    Q_MODE, Q_J, Q_B, Q_K, Q_PROFILE, Q_THETA_REF, Q_F_LIMIT,
    Q_KP, Q_KI, Q_KD, Q_D_TAU, Q_U_LIMIT, Q_DT,
    Q_GEAR, Q_RP, Q_KT, Q_I_LIMIT, Q_SLACK_N, Q_MIN_TENSION_N,
    N_QPARAMS,
) = range(20)
# fmt: on

# --- state columns --------------------------------------------------------------------------
# fmt: off
# R_LAW: this tick's F_r of the law (clamped to [0, limit] and ramped in) before the minimum
# tension: the trial's force_ref_law (trial-format.md)
(R_INTEGRAL, R_DERIV, R_PREV_ERROR, R_HAS_PREV, R_LAW, N_RSTATE) = range(6)
# fmt: on

MODE_CLOSED_LOOP = 0.0
MODE_OPEN_LOOP = 1.0
PROFILE_SINE = 0.0
PROFILE_LINEAR = 1.0


@nb.njit(cache=True, inline="always")
def impedance_force(theta: float, thd: float, thdd: float, q: np.ndarray) -> float:
    """Virtual impedance, eq. 12 divided by r1 (eq. 13), with theta_r constant (Sec. V-A: the
    desired trajectory is 0, so its rate and acceleration are 0):
    F_r = J (thdd_a - 0) + B (thd_a - 0) + K s(theta_a - theta_r), s = sin (eq. 14) or identity.
    With J = 0, B = 20 N s/rad, K = 200 N and s = sin this is eq. 14."""
    dth = theta - q[Q_THETA_REF]
    spring = math.sin(dth) if q[Q_PROFILE] == PROFILE_SINE else dth
    return float(q[Q_J] * thdd + q[Q_B] * thd + q[Q_K] * spring)


@nb.njit(cache=True)
def step(
    q: np.ndarray,
    r: np.ndarray,
    sensors: np.ndarray,
    ramp: float,
    commands: np.ndarray,
    force_ref: np.ndarray,
    t: float,
    ref: np.ndarray,
) -> None:
    """One control tick for every plant of the batch.

    The reference is the virtual impedance, or, on a bench trial (``ref[b]`` of
    :mod:`exo_cli.control.reference` not of the impedance kind), the prescribed reference at
    protocol time ``t``. ``ramp`` in [0, 1] scales the clamped reference in at the start.
    Closed loop: the reference is held at least at ``Q_MIN_TENSION_N`` (a cable cannot push,
    and with a load-cell zero offset of e N a reference of 0 would make the loop hold a true
    tension of -e: slack for a positive offset; a floor above the worst offset keeps the cable
    taut either way); a discrete PID on the load-cell force error outputs the motor velocity
    reference (mode 1), with a first-order filtered derivative and conditional-integration
    anti-windup. Open loop: the current reference from the force reference through the ideal
    transmission i = F r_p / (N K_t) (mode 2), no load-cell feedback.
    """
    for b in range(q.shape[0]):
        force_ref[b] = step_one(q[b], r[b], sensors[b], ramp, commands[b], t, ref[b])


@nb.njit(cache=True)
def step_one(
    q: np.ndarray, rb: np.ndarray, sensors: np.ndarray, ramp: float, commands: np.ndarray, t: float, ref: np.ndarray
) -> float:
    """:func:`step` of one plant (its rows of the batch's arrays); returns its force reference."""
    if ref[F_KIND] == KIND_IMPEDANCE:
        f = impedance_force(sensors[S_TRUNK_ANGLE], sensors[S_TRUNK_VELOCITY], sensors[S_TRUNK_ACCELERATION], q)
    else:
        f = reference_at(t, ref)
    # clamp to [0, limit] (a cable only pulls), then ramp in; NaN maps to 0
    if not (f > 0.0):
        f = 0.0
    elif f > q[Q_F_LIMIT]:
        f = q[Q_F_LIMIT]
    rb[R_LAW] = f * min(max(ramp, 0.0), 1.0)  # force_ref_law: the law before the floor
    if q[Q_MODE] != MODE_OPEN_LOOP and f < q[Q_MIN_TENSION_N]:
        f = q[Q_MIN_TENSION_N]  # the minimum cable tension (taut whatever the zero offset)
    f *= min(max(ramp, 0.0), 1.0)
    if q[Q_MODE] == MODE_OPEN_LOOP:
        i = f * q[Q_RP] / (q[Q_GEAR] * q[Q_KT])  # f is finite and in [0, limit]
        commands[C_MODE] = 2.0
        commands[C_VELOCITY_REF] = 0.0
        commands[C_CURRENT_REF] = min(i, q[Q_I_LIMIT])
        return f
    dt = q[Q_DT]
    err = f - sensors[S_FORCE]
    if not math.isfinite(err):
        err = 0.0
    raw_d = (err - rb[R_PREV_ERROR]) / dt if rb[R_HAS_PREV] > 0.0 else 0.0
    # derivative through a first-order filter (backward Euler, time constant Q_D_TAU)
    a = dt / (q[Q_D_TAU] + dt)
    rb[R_DERIV] += a * (q[Q_KD] * raw_d - rb[R_DERIV])
    rb[R_PREV_ERROR] = err
    rb[R_HAS_PREV] = 1.0
    lim = q[Q_U_LIMIT]
    # a cable cannot push: below the guard force (the slack guard, or the minimum tension as
    # ramped in) the loop never pays cable out, so a load-cell offset smaller than the minimum
    # tension can never make it pay the cable out into slack; with the force also above the
    # reference (a ramp), integrating the error would only wind out slack
    guard = max(q[Q_SLACK_N], q[Q_MIN_TENSION_N] * min(max(ramp, 0.0), 1.0))
    below = sensors[S_FORCE] < guard
    slack = below and err < 0.0
    low = 0.0 if below else -lim
    if rb[R_INTEGRAL] < low:
        rb[R_INTEGRAL] = low  # anti-windup against the guard's limit: no stored pay-out
    u = q[Q_KP] * err + rb[R_INTEGRAL] + rb[R_DERIV]
    if u > lim:
        u = lim
        saturated = 1.0
    elif u < low:
        u = low
        saturated = -1.0
    else:
        saturated = 0.0
    # anti-windup: integrate unless saturated and the error pushes further into the limit
    if not slack and (saturated == 0.0 or saturated * err < 0.0):
        rb[R_INTEGRAL] += q[Q_KI] * err * dt
        rb[R_INTEGRAL] = min(max(rb[R_INTEGRAL], low), lim)
    if not (math.isfinite(u) and math.isfinite(rb[R_INTEGRAL]) and math.isfinite(rb[R_DERIV])):
        # absurd inputs (the supervisor stops the trial on them): never send a non-finite
        # command, and do not carry the poisoned state into the next tick
        u = 0.0
        rb[R_INTEGRAL] = 0.0
        rb[R_DERIV] = 0.0
        rb[R_HAS_PREV] = 0.0
    commands[C_MODE] = 1.0
    commands[C_VELOCITY_REF] = u
    commands[C_CURRENT_REF] = 0.0
    return f


@nb.njit(cache=True)
def reset(r: np.ndarray) -> None:
    for b in range(r.shape[0]):
        r[b, :] = 0.0
