"""Compiled physics of the simulated plant: one call advances a whole batch by one tick.

Each row of the parameter matrix ``p`` is one plant (indices ``P_*``); each row of the state
matrix ``x`` its state (``X_*``). The loops run over the batch and over the substeps inside
numba, so a batch of one pays no per-substep Python or numpy overhead and a batch of a thousand
shares one call (``design/plant.md``, "Design for batches"). Equations are cited inline; the
parameters and their sources are in :mod:`exo_cli.plant.sim.params`.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from exo_cli.plant.base import (
    C_CURRENT_REF,
    C_MODE,
    C_VELOCITY_REF,
    FLAG_ENABLED,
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
)
from exo_cli.plant.sim.noise import normal

# --- parameter columns ----------------------------------------------------------------------
# fmt: off
(
    P_KT, P_J, P_VISC, P_COULOMB, P_WEPS, P_GEAR, P_RP, P_ETA_D, P_ETA_B, P_BACKLASH_M,
    P_DRIVE_DT, P_NSUB, P_I_TAU, P_I_MAX, P_KPV, P_KIV, P_W_LIMIT, P_CAN_DELAY,
    P_MU, P_DELTA, P_KB, P_T0, P_SLACK,
    P_K_LOW, P_STIFFEN, P_C_INT, P_GAMMA, P_CPB,
    P_IMU_RATE, P_IMU_LAT, P_IMU_NOISE, P_GYRO_NOISE, P_ACC_NOISE, P_IMU_OFFSET,
    P_DYN_A1, P_DYN_A2, P_DYN_A3, P_DYN_F1, P_DYN_F2, P_DYN_F3, P_DYN_P1, P_DYN_P2, P_DYN_P3,
    P_LC_FS, P_LC_NOISE, P_LC_OFFSET, P_LC_DRIFT, P_LC_LSB, P_LC_ALPHA, P_CURRENT_NOISE,
    P_TICK_DT, P_BOTTOM_FRACTION, P_PAUSE,
    P_IRR_A1, P_IRR_A2, P_IRR_A3, P_IRR_A4, P_IRR_F1, P_IRR_F2, P_IRR_F3, P_IRR_F4,
    P_IRR_P1, P_IRR_P2, P_IRR_P3, P_IRR_P4, P_K_SCALE, P_SENSOR_DELAY,
    P_LC_WARM_TAU, P_REST_GAP, P_CYCLE_S,
    N_PARAMS,
) = range(71)
# fmt: on

# --- state columns --------------------------------------------------------------------------
# fmt: off
(
    X_T, X_TICK, X_Q, X_W, X_I, X_IREF, X_VINT, X_XP, X_U, X_UDOT, X_Z, X_LCF,
    X_MODE, X_VREF, X_CREF, X_APPLIED, X_ISSUED, X_SUB, X_CYCLE_PTR,
    X_TE, X_TM, X_XE, X_FAULT_FLAGS, X_MU_THETA, X_IGNORE,
    X_IMU_FRAME, X_IMU_ANGLE, X_IMU_RATE, X_IMU_ACC, X_TH1_T, X_TH1, X_TH1_PTR, X_EZ_ARG, X_EZ,
    N_STATE,
) = range(35)
# fmt: on
# Caches of pure functions, so that a value is computed once and not again (the results are the
# same to the bit, the arguments compared exactly; NaN: empty). X_IMU_*: the IMU's frame
# X_IMU_FRAME as read_sensors reports it before the tick's time and age (a frame is held for
# several ticks: 500 Hz against 1 kHz). X_TH1*: the trunk angle and motion cycle advance found
# at the end of the last tick, at time X_TH1_T, which is usually the next tick's start.
# X_EZ: the capstan factor exp(mu Theta z / 2) at the end of the last tick, of the argument
# X_EZ_ARG, usually the next tick's first substep's.

#: recorded-motion table (``SimPlant(recorded=...)``, the replay of a recorded trial): one row per
#: tick; an empty table (0 rows) means the prescribed motion of :func:`trajectory`
R_TRUE, R_ANGLE, R_RATE, R_ACC, R_CYCLE, N_REC = range(6)

QUEUE = 32  # pending drive commands in flight on the CAN link (delay <= 20 ms at 1 kHz)
# drive-side sensor history (one row per tick), for the drive-to-host transport delay
H_FORCE, H_CURRENT, H_VELOCITY, H_POSITION, N_HIST = range(5)


@nb.njit(cache=True, inline="always")  # inlined: where only the angle is used, the rest is not computed
def trajectory(
    t: float, starts: np.ndarray, peaks: np.ndarray, p: np.ndarray, ptr: int
) -> tuple[float, float, float, int]:
    """Prescribed trunk motion theta(t) (rad), its rate and acceleration.

    Motion cycle k runs from ``starts[k]`` to ``starts[k + 1]``: a minimum-jerk flexion to
    ``peaks[k]`` over ``P_BOTTOM_FRACTION`` of the moving time, an optional pause, and a
    minimum-jerk extension back to upright (``design/plant.md``: smooth, raised cosine or
    minimum jerk). On top rides a small irregularity (four sines, ``P_IRR_*``) scaled by the
    progress of the bend, so that the subject stands still when upright. ``ptr`` is the cycle
    found last time (the search starts there).
    """
    n = peaks.shape[0]
    if t < starts[0] or t >= starts[n]:
        return 0.0, 0.0, 0.0, ptr
    k = ptr
    if k < 0 or k >= n or t < starts[k]:
        k = 0
    while k < n - 1 and t >= starts[k + 1]:
        k += 1
    d = starts[k + 1] - starts[k]
    if d > p[P_REST_GAP]:
        # a standing rest follows this cycle (protocol timing.rest_s): the cycle keeps its
        # nominal duration and the subject stands still until the next cue
        d = p[P_CYCLE_S]
    pause = p[P_PAUSE]
    moving = d - pause
    tf = p[P_BOTTOM_FRACTION] * moving
    te = moving - tf
    tau = t - starts[k]
    if tau < tf:
        sg = tau / tf
        sign = 1.0
        span = tf
    elif tau < tf + pause:
        sg = 1.0
        sign = 0.0
        span = 1.0
    else:
        sg = 1.0 - (tau - tf - pause) / te
        sign = -1.0
        span = te
    sg = min(max(sg, 0.0), 1.0)
    # minimum jerk s = 10 g^3 - 15 g^4 + 6 g^5 (Flash and Hogan, J Neurosci 1985)
    s = sg * sg * sg * (10.0 - 15.0 * sg + 6.0 * sg * sg)
    sd = sign * 30.0 * sg * sg * (1.0 - sg) * (1.0 - sg) / span
    sdd = abs(sign) * (60.0 * sg - 180.0 * sg * sg + 120.0 * sg * sg * sg) / (span * span)
    # irregularity e(t), scaled by s: theta = (A + e) s
    e = 0.0
    ed = 0.0
    edd = 0.0
    for i in range(4):
        a = p[P_IRR_A1 + i]
        w = p[P_IRR_F1 + i]
        ph = w * t + p[P_IRR_P1 + i]
        e += a * math.sin(ph)
        ed += a * w * math.cos(ph)
        edd -= a * w * w * math.sin(ph)
    amp = peaks[k] + e
    pos = amp * s
    vel = amp * sd + ed * s
    acc = amp * sdd + 2.0 * ed * sd + edd * s
    return pos, vel, acc, k


@nb.njit(cache=True, inline="always")
def interface_force(u: float, k_low: float, a: float, scale: float) -> float:
    """Braces and soft tissue, a stiffening spring whose tangent stiffness is
    scale (k_low + a F) (``design/plant.md``: 2-5 N/mm at low load rising to 10-20 N/mm near
    200 N, x0.5-x2 per subject): F(u) = k_low / a (exp(a scale u) - 1); linear when a = 0;
    zero when not compressed."""
    if u <= 0.0:
        return 0.0
    if a <= 0.0:
        return scale * k_low * u
    au = min(a * scale * u, 30.0)
    return k_low / a * (math.exp(au) - 1.0)


@nb.njit(cache=True, inline="always")
def cable_tension(xp: float, xe: float, kb: float, t0: float) -> float:
    """Mean cable tension T = max(0, T0 + k_b (x_m - x_e)): slack allowed, never pushes."""
    tension = t0 + kb * (xp - xe)
    return tension if tension > 0.0 else 0.0


@nb.njit(cache=True)
def initial_state(p: np.ndarray, x: np.ndarray, bends: np.ndarray) -> None:
    """At rest, standing upright, the cable slack by ``P_SLACK`` (just donned)."""
    for b in range(p.shape[0]):
        x[b, :] = 0.0
        xe = 0.0
        xp = xe - p[b, P_T0] / p[b, P_KB] - p[b, P_SLACK]
        x[b, X_XP] = xp
        # the gearbox output rests on the loaded flank of the backlash
        x[b, X_Q] = (xp + 0.5 * p[b, P_BACKLASH_M]) * p[b, P_GEAR] / p[b, P_RP]
        x[b, X_XE] = xe
        x[b, X_APPLIED] = -1.0
        x[b, X_ISSUED] = -1.0
        x[b, X_CYCLE_PTR] = 0.0
        x[b, X_FAULT_FLAGS] = 0.0
        x[b, X_MU_THETA] = p[b, P_MU] * (bends[b, 0] if bends.shape[1] > 0 else 1.0)
        x[b, X_IMU_FRAME] = math.nan  # the caches empty
        x[b, X_TH1_T] = math.nan
        x[b, X_EZ_ARG] = math.nan


@nb.njit(cache=True)
def push_command(x: np.ndarray, queue: np.ndarray, commands: np.ndarray) -> None:
    """Put this tick's command on the (delayed) CAN link of every plant."""
    for b in range(x.shape[0]):
        push_command_one(x[b], queue[b], commands[b])


@nb.njit(cache=True)
def push_command_one(x: np.ndarray, queue: np.ndarray, commands: np.ndarray) -> None:
    """:func:`push_command` of one plant."""
    k = int(x[X_TICK])
    slot = k % QUEUE
    queue[slot, 0] = commands[C_MODE]
    queue[slot, 1] = commands[C_VELOCITY_REF]
    queue[slot, 2] = commands[C_CURRENT_REF]
    x[X_ISSUED] = k


@nb.njit(cache=True)
def advance(
    p: np.ndarray,
    x: np.ndarray,
    queue: np.ndarray,
    starts: np.ndarray,
    peaks: np.ndarray,
    bends: np.ndarray,
    keys: np.ndarray,
    hist: np.ndarray,
    rec: np.ndarray,
) -> None:
    """Integrate every plant of the batch over one control tick.

    Substeps of ``P_DRIVE_DT / P_NSUB``; the drive's discrete velocity PI runs once per drive
    period, its current loop is an exact first-order lag, the motor and the tissue node are
    integrated semi-implicitly, the friction state exactly for the substep's sliding velocity.
    """
    for b in range(p.shape[0]):
        _advance_one(p[b], x[b], queue[b], starts[b], peaks[b], bends[b], keys[b], hist[b], rec[b])


@nb.njit(cache=True, error_model="numpy")
def _advance_one(
    p: np.ndarray,
    x: np.ndarray,
    queue: np.ndarray,
    starts: np.ndarray,
    peaks: np.ndarray,
    bends: np.ndarray,
    key: np.uint64,
    hist: np.ndarray,
    rec: np.ndarray,
) -> None:
    advance_tick(p, advance_constants(p), x, queue, starts, peaks, bends, key, hist, rec)


#: what :func:`advance_constants` returns
AdvanceConstants = tuple[int, float, int, float, float, float, float, float, float, float]


@nb.njit(cache=True, error_model="numpy")
def advance_constants(p: np.ndarray) -> AdvanceConstants:
    """The quantities :func:`advance_tick` derives from a plant's parameters alone, the same
    every tick: (substeps per drive period, substep, substeps per tick, the current loop's gain
    per substep, cable metres per motor radian, cable paid out per radian of trunk flexion, the
    velocity loop's integral gain x drive period, 1 / eta_d, 1 / J, the slack offset T0 / k_b).
    A loop that runs many ticks of one plant takes them once (:mod:`exo_cli.run.sim_block`)."""
    drive_dt = p[P_DRIVE_DT]
    nsub = int(p[P_NSUB])
    dt = drive_dt / nsub
    n_sub_tick = int(round(p[P_TICK_DT] / dt))
    cur_gain = 1.0 - math.exp(-dt / p[P_I_TAU])
    ratio = p[P_RP] / p[P_GEAR]  # cable metres per motor radian
    payout = p[P_CPB] * p[P_GAMMA]  # cable paid out per radian of trunk flexion
    kiv_dt = p[P_KIV] * drive_dt
    return nsub, dt, n_sub_tick, cur_gain, ratio, payout, kiv_dt, 1.0 / p[P_ETA_D], 1.0 / p[P_J], p[P_T0] / p[P_KB]


@nb.njit(cache=True, error_model="numpy")
def advance_tick(
    p: np.ndarray,
    consts: AdvanceConstants,
    x: np.ndarray,
    queue: np.ndarray,
    starts: np.ndarray,
    peaks: np.ndarray,
    bends: np.ndarray,
    key: np.uint64,
    hist: np.ndarray,
    rec: np.ndarray,
) -> None:
    """One plant over one control tick (:func:`advance`), ``consts`` its
    :func:`advance_constants`."""
    nsub, dt, n_sub_tick, cur_gain, ratio, payout, kiv_dt, inv_eta_d, inv_j, slack_offset = consts
    tick_dt = p[P_TICK_DT]
    kb = p[P_KB]
    t0 = p[P_T0]
    bl = p[P_BACKLASH_M]
    k_low = p[P_K_LOW]
    stiffen = p[P_STIFFEN]
    c_int = p[P_C_INT]
    delta = p[P_DELTA]
    weps = p[P_WEPS]
    every_sub = nsub == 1
    tick = int(x[X_TICK])
    t = x[X_T]
    n_cycles = peaks.shape[0]
    # the trunk moves slowly against the substep: evaluate the prescribed motion at both ends of
    # the tick and interpolate linearly (error below 1e-8 m of cable at 1 kHz)
    ptr = int(x[X_CYCLE_PTR])
    if rec.shape[0] > 0:
        # recorded motion: the tabled angle at both ends of the tick (the cycle from its column)
        th0 = recorded_angle(rec, tick)
        th1 = recorded_angle(rec, tick + 1)
        c = int(rec[min(tick, rec.shape[0] - 1), R_CYCLE])
        ptr = c if c >= 0 else ptr
    else:
        if x[X_TH1_T] == t:
            # the last tick's end is this tick's start: the same call, started from the same
            # cycle (X_CYCLE_PTR has not moved since), so the same angle and cycle
            th0 = x[X_TH1]
            ptr = int(x[X_TH1_PTR])
        else:
            th0, _, _, ptr = trajectory(t, starts, peaks, p, ptr)
        t1 = t + tick_dt
        th1, _, _, ptr1 = trajectory(t1, starts, peaks, p, ptr)
        x[X_TH1_T] = t1
        x[X_TH1] = th1
        x[X_TH1_PTR] = ptr1
    x[X_CYCLE_PTR] = ptr
    bend = bends[min(max(ptr, 0), n_cycles - 1)] if n_cycles > 0 else 0.0
    mu_theta = p[P_MU] * bend
    x[X_MU_THETA] = mu_theta
    half_mu_theta = 0.5 * mu_theta
    dpay = payout * (th1 - th0) / n_sub_tick  # cable paid out per substep
    # parameters used in the substep loop, as locals
    can_delay = p[P_CAN_DELAY]
    w_limit = p[P_W_LIMIT]
    kpv = p[P_KPV]
    imax = p[P_I_MAX]
    k_scale = p[P_K_SCALE]
    eta_b = p[P_ETA_B]
    kt = p[P_KT]
    visc = p[P_VISC]
    coulomb = p[P_COULOMB]
    ignore = x[X_IGNORE] != 0.0
    faulted = int(x[X_FAULT_FLAGS]) != 0
    # state, as locals (written back after the loop)
    applied = int(x[X_APPLIED])
    issued = int(x[X_ISSUED])
    mode = int(x[X_MODE])
    vref = x[X_VREF]
    cref = x[X_CREF]
    sub = int(x[X_SUB])
    iref = x[X_IREF]
    vint = x[X_VINT]
    cur = x[X_I]
    u = x[X_U]
    udot = x[X_UDOT]
    xp = x[X_XP]
    z = x[X_Z]
    w = x[X_W]
    q = x[X_Q]
    p_h = payout * th0
    xe = u - p_h
    t_exo = x[X_TE]
    t_motor = x[X_TM]
    # the capstan factor of the first substep: the last tick's end's, unless mu Theta or z moved
    ez = x[X_EZ] if half_mu_theta * z == x[X_EZ_ARG] else math.exp(half_mu_theta * z)
    for _ in range(n_sub_tick):
        # --- the CAN link: apply every command whose transport delay has elapsed
        while applied < issued and not ignore and (applied + 1) * tick_dt + can_delay <= t + 1e-12:
            applied += 1
            slot = applied % QUEUE
            mode = int(queue[slot, 0])
            vref = queue[slot, 1]
            cref = queue[slot, 2]
        active = 0 if faulted else mode
        # --- the drive's loops, once per drive period (velocity PI -> current reference)
        if every_sub or sub % nsub == 0:  # (no integer division when the drive runs every substep)
            if active == 1:
                wref = min(max(vref, -w_limit), w_limit)
                err = wref - w
                iref = kpv * err + vint
                if iref > imax:
                    iref = imax
                    if err < 0.0:
                        vint += kiv_dt * err
                elif iref < -imax:
                    iref = -imax
                    if err > 0.0:
                        vint += kiv_dt * err
                else:
                    vint += kiv_dt * err
            elif active == 2:
                iref = min(max(cref, -imax), imax)
                vint = 0.0
            else:
                iref = 0.0
                vint = 0.0
        sub += 1
        # current loop: first-order lag of bandwidth 1 / (2 pi tau), exact over the substep
        cur += (iref - cur) * cur_gain
        # --- Bowden cable: capstan friction with a smooth friction state
        tension = cable_tension(xp, xe, kb, t0)
        t_motor = tension * ez  # T_m = T exp(+mu Theta z / 2): reeling in, the motor pulls harder
        t_exo = tension / ez  # T_e = T exp(-mu Theta z / 2)
        # --- braces and soft tissue: massless node, c du/dt = T_e - F_spring(u)
        f_int = interface_force(u, k_low, stiffen, k_scale)
        udot = (t_exo - f_int) / c_int
        u_new = u + udot * dt
        if u_new <= 0.0:
            u_new = 0.0
            udot = -u / dt
        # --- motor, gear and pulley
        sw = math.tanh(w / weps)
        # gear losses follow the power flow: driving (w > 0, reeling in) 1/eta_d, back-driven eta_b
        eff = 0.5 * (1.0 + sw) * inv_eta_d + 0.5 * (1.0 - sw) * eta_b
        tau_load = t_motor * ratio * eff
        wdot = (kt * cur - tau_load - visc * w - coulomb * sw) * inv_j
        w += wdot * dt
        q += w * dt
        # backlash: the pulley follows the gearbox output within the play; a taut cable pulls
        # it onto the pay-out flank (massless play operator)
        xg = q * ratio
        lo = xg - 0.5 * bl
        hi = xg + 0.5 * bl
        p_h += dpay
        xe_new = u_new - p_h
        xp_new = min(max(xp, lo), hi)
        slack_pos = xe_new - slack_offset
        if xp_new > slack_pos:
            xp_new = max(lo, slack_pos)
        # friction state: dz/dt = (v_s / delta)(1 - z sign v_s), exact for constant v_s
        v_s = 0.5 * ((xp_new - xp) + (xe_new - xe)) / dt
        if v_s != 0.0:
            target = 1.0 if v_s > 0.0 else -1.0
            z = target + (z - target) * math.exp(-abs(v_s) * dt / delta)
        u = u_new
        xp = xp_new
        xe = xe_new
        t += dt
        ez = math.exp(half_mu_theta * z)  # the next substep's (after the last, the tick's end's)
    x[X_APPLIED] = applied
    x[X_MODE] = mode
    x[X_VREF] = vref
    x[X_CREF] = cref
    x[X_SUB] = sub
    x[X_IREF] = iref
    x[X_VINT] = vint
    x[X_I] = cur
    x[X_U] = u
    x[X_UDOT] = udot
    x[X_XP] = xp
    x[X_XE] = xe
    x[X_Z] = z
    x[X_W] = w
    x[X_Q] = q
    x[X_TE] = t_exo
    x[X_TM] = t_motor
    # end-of-tick quantities at the new time
    tick += 1
    t = tick * tick_dt
    x[X_T] = t
    x[X_TICK] = tick
    x[X_EZ_ARG] = half_mu_theta * z  # = 0.5 x[X_MU_THETA] x[X_Z]: ez is its exponential
    x[X_EZ] = ez
    tension = cable_tension(x[X_XP], x[X_XE], kb, t0)
    x[X_TE] = tension / ez
    x[X_TM] = tension * ez
    # load cell sampled by the drive's ADC once per tick, through its first-order low-pass
    # thermal zero drift, first order towards its settled value as the cell warms up (params.py)
    drift = p[P_LC_DRIFT] * (1.0 - math.exp(-t / p[P_LC_WARM_TAU]))
    raw = x[X_TE] + p[P_LC_OFFSET] + drift + p[P_LC_NOISE] * normal(key, 0, tick)
    x[X_LCF] += p[P_LC_ALPHA] * (raw - x[X_LCF])
    record_drive_sensors(p, x, key, hist)


@nb.njit(cache=True, inline="always")
def recorded_angle(rec: np.ndarray, tick: int) -> float:
    """The true trunk angle of a recorded-motion table at the start of ``tick`` (held after
    its end)."""
    return float(rec[min(max(tick, 0), rec.shape[0] - 1), R_TRUE])


@nb.njit(cache=True)
def record_drive_sensors(p: np.ndarray, x: np.ndarray, key: np.uint64, hist: np.ndarray) -> None:
    """What the drive measures at this tick (load cell through its ADC, current, encoder),
    kept for the drive-to-host transport delay."""
    tick = int(x[X_TICK])
    i = tick % QUEUE
    lsb = p[P_LC_LSB]
    fs = p[P_LC_FS]
    f = round(x[X_LCF] / lsb) * lsb
    hist[i, H_FORCE] = min(max(f, -fs), fs)
    hist[i, H_CURRENT] = x[X_I] + p[P_CURRENT_NOISE] * normal(key, 4, tick)
    hist[i, H_VELOCITY] = x[X_W]
    hist[i, H_POSITION] = x[X_Q]


@nb.njit(cache=True)
def init_history(p: np.ndarray, x: np.ndarray, keys: np.ndarray, hist: np.ndarray) -> None:
    for b in range(p.shape[0]):
        record_drive_sensors(p[b], x[b], keys[b], hist[b])
        for j in range(QUEUE):  # element by element: a slice assignment compiles numba's
            for c in range(hist.shape[2]):  # broadcasting and its error messages (1 s cold)
                hist[b, j, c] = hist[b, 0, c]


@nb.njit(cache=True)
def read_sensors(
    p: np.ndarray,
    x: np.ndarray,
    starts: np.ndarray,
    peaks: np.ndarray,
    keys: np.ndarray,
    hist: np.ndarray,
    sensors: np.ndarray,
    rec: np.ndarray,
) -> None:
    """The sensor sample every plant would report now: the IMU's latest frame, and the drive's
    measurements as they were ``P_SENSOR_DELAY`` ago (they come back over CAN)."""
    for b in range(p.shape[0]):
        read_sensors_one(p[b], x[b], starts[b], peaks[b], keys[b], hist[b], sensors[b], rec[b])


@nb.njit(cache=True)
def read_sensors_one(
    p: np.ndarray,
    x: np.ndarray,
    starts: np.ndarray,
    peaks: np.ndarray,
    key: np.uint64,
    hist: np.ndarray,
    sensors: np.ndarray,
    rec: np.ndarray,
) -> None:
    """:func:`read_sensors` of one plant (its rows of the batch's arrays)."""
    t = x[X_T]
    tick = int(x[X_TICK])
    # IMU: the latest frame j, reporting the motion ``latency`` earlier, with a mounting
    # offset, a slowly varying fusion error and white noise on angle, rate and acceleration
    rate = p[P_IMU_RATE]
    j = int(math.floor(t * rate + 1e-9))
    tj = j / rate
    ts = tj - p[P_IMU_LAT]
    sensors[S_TIME] = t
    if rec.shape[0] > 0:
        # recorded motion: the IMU reports what was recorded at this tick, as it was
        i = min(tick, rec.shape[0] - 1)
        sensors[S_TRUNK_ANGLE] = rec[i, R_ANGLE]
        sensors[S_TRUNK_VELOCITY] = rec[i, R_RATE]
        sensors[S_TRUNK_ACCELERATION] = rec[i, R_ACC]
        sensors[S_IMU_AGE] = 0.0
    else:
        if x[X_IMU_FRAME] != j:  # a new frame (a frame is a pure function of j: cached)
            th, thd, thdd, _ = trajectory(ts, starts, peaks, p, 0)
            dyn = (
                p[P_DYN_A1] * math.sin(p[P_DYN_F1] * tj + p[P_DYN_P1])
                + p[P_DYN_A2] * math.sin(p[P_DYN_F2] * tj + p[P_DYN_P2])
                + p[P_DYN_A3] * math.sin(p[P_DYN_F3] * tj + p[P_DYN_P3])
            )
            # the fusion error grows with the bend (it is a dynamic error: none standing still)
            progress = min(abs(th) / max(peaks[0], 0.1), 1.5) if peaks.shape[0] > 0 else 0.0
            x[X_IMU_ANGLE] = th + p[P_IMU_OFFSET] + dyn * progress + p[P_IMU_NOISE] * normal(key, 1, j)
            x[X_IMU_RATE] = thd + p[P_GYRO_NOISE] * normal(key, 2, j)
            x[X_IMU_ACC] = thdd + p[P_ACC_NOISE] * normal(key, 3, j)
            x[X_IMU_FRAME] = j
        sensors[S_TRUNK_ANGLE] = x[X_IMU_ANGLE]
        sensors[S_TRUNK_VELOCITY] = x[X_IMU_RATE]
        sensors[S_TRUNK_ACCELERATION] = x[X_IMU_ACC]
        sensors[S_IMU_AGE] = t - tj
    # drive-side measurements, delayed by the return transport (linear between ticks)
    age = p[P_SENSOR_DELAY] / p[P_TICK_DT]
    back = int(math.floor(age))
    frac = age - back
    k0 = max(tick - back, 0)
    k1 = max(k0 - 1, 0)
    i0 = k0 % QUEUE  # (rows indexed in place: a row's view costs two reference counts)
    i1 = k1 % QUEUE
    sensors[S_FORCE] = hist[i0, H_FORCE] + (hist[i1, H_FORCE] - hist[i0, H_FORCE]) * frac
    sensors[S_MOTOR_CURRENT] = hist[i0, H_CURRENT] + (hist[i1, H_CURRENT] - hist[i0, H_CURRENT]) * frac
    sensors[S_MOTOR_VELOCITY] = hist[i0, H_VELOCITY] + (hist[i1, H_VELOCITY] - hist[i0, H_VELOCITY]) * frac
    sensors[S_MOTOR_POSITION] = hist[i0, H_POSITION] + (hist[i1, H_POSITION] - hist[i0, H_POSITION]) * frac
    sensors[S_DRIVE_AGE] = p[P_SENSOR_DELAY]
    flags = int(x[X_FAULT_FLAGS])
    if int(x[X_MODE]) != 0 and flags == 0:
        flags |= FLAG_ENABLED
    sensors[S_DRIVE_FLAGS] = flags
    sensors[S_COUNTER_LAG] = x[X_ISSUED] - x[X_APPLIED]


@nb.njit(cache=True)
def read_truth(
    p: np.ndarray, x: np.ndarray, starts: np.ndarray, peaks: np.ndarray, truth: np.ndarray, rec: np.ndarray
) -> None:
    """The true state, in the order of ``exo_cli.trial.schema.TRUTH``."""
    for b in range(p.shape[0]):
        read_truth_one(p[b], x[b], starts[b], peaks[b], truth[b], rec[b])


@nb.njit(cache=True)
def read_truth_one(
    p: np.ndarray, x: np.ndarray, starts: np.ndarray, peaks: np.ndarray, truth: np.ndarray, rec: np.ndarray
) -> None:
    """:func:`read_truth` of one plant."""
    if rec.shape[0] > 0:
        th = recorded_angle(rec, int(x[X_TICK]))
    else:
        th, _, _, _ = trajectory(x[X_T], starts, peaks, p, 0)
    truth[0] = th
    truth[1] = x[X_TE]
    truth[2] = x[X_TM]
    truth[3] = x[X_XP]
    truth[4] = x[X_XE]
    truth[5] = x[X_Z]
    truth[6] = p[P_KT] * x[X_I]
