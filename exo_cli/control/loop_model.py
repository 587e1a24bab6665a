"""The PID force loop as python-control objects: open loop, closed loop, crossover and margins.

The loop is the one of :mod:`exo_cli.control.tuning`'s docstring: the controller C(s) turns the
force error into a motor velocity reference, the drive's velocity loop makes the motor follow it,
the cable speed integrates into force through the series stiffness of cable and interface, and
the load cell's filter and the CAN transport sit in the loop:

    L(s) = C(s) P(s) exp(-s tau_f) H(s) exp(-s tau_b),

with P the forward plant (velocity reference -> true force at the exoskeleton end), tau_f the
forward delay (command transport plus half a control period, the zero-order hold), H the
load-cell filter and tau_b the return delay (the load cell comes back over CAN). Two closed
loops: reference -> measured force (the load cell, what a trial records as ``force``),
L / (1 + L), and reference -> true force, C P exp(-s tau_f) / (1 + L).

Two ways to build it:

- :func:`loop_from_design_inputs`: exactly the designer's model of ``tuning.py`` (first-order
  velocity loop, the static series stiffness, ``delay_s`` split evenly between the two
  directions); its crossover and margins agree with the hand-written rule (tests).
- :func:`loop_from_plant`: the simulated (or identified) plant's own parameters at an operating
  force: the cable in series with the stiffening interface's tangent stiffness
  scale (k_low + a F) and the interface's damper (``exo_cli.plant.sim.kernel.interface_force``:
  a Kelvin-Voigt node, so the stiffness rises from the static series value towards the cable's
  above k_i / c), the drive's velocity PI placed on the rotor inertia with the current loop's
  lag and the cable's load on the motor (``exo_cli.plant.sim.plant``), the CAN delays, and the
  drive's load-cell filter, which is updated once per control tick and so leads the continuous
  filter by half a tick. Left out (they are not linear): Coulomb friction, backlash, the
  sheath's capstan friction (it scales the exo-end force by exp(-+mu Theta / 2) with the
  direction of motion), the drive's limits; and the controller's own discretisation beyond the
  hold (its integral lags half a tick more, a fraction of a degree at the crossover).

Margins and crossover are python-control's algorithm (``control.stability_margins``, evaluated
vectorised: :func:`_margins`) on the open loop's frequency response with the exact delays; the
transfer-function objects (and :func:`step_response`) carry the delays as Pade approximations of
order :data:`PADE_ORDER`, and a test checks that both agree where they are used. Pure functions,
SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from exo_cli.control.tuning import PidDesignInputs

if TYPE_CHECKING:
    from exo_cli.plant.sim.params import SimParams
    from exo_cli.protocol.schema import PidConfig

#: order of the Pade approximation of each delay in the rational loop (phase error below
#: 0.01 deg up to 2 kHz for the 5 ms delays of the force loop: tests/control/test_loop_model.py)
PADE_ORDER = 6

Signal = Literal["measured", "true"]


@dataclass(frozen=True)
class LoopModel:
    """The force loop at one operating point (see the module docstring).

    ``open_loop``, ``closed_loop`` (reference -> measured force) and ``closed_loop_true``
    (reference -> true force) are ``control.StateSpace`` objects with Pade delays; the parts
    (``controller``, ``forward``, ``sensor`` as transfer functions, and the two delays) give
    the exact response.
    """

    open_loop: Any
    closed_loop: Any
    crossover_rad_s: float
    phase_margin_deg: float
    gain_margin_db: float
    series_stiffness_n_per_m: float
    closed_loop_true: Any
    phase_crossover_rad_s: float
    controller: Any
    forward: Any
    sensor: Any
    forward_delay_s: float
    feedback_delay_s: float

    @property
    def crossover_hz(self) -> float:
        return self.crossover_rad_s / (2 * math.pi)


def _tf(num: list[float], den: list[float]) -> Any:
    import control

    return control.tf(num, den)


def pid_tf(kp: float, ki: float, kd: float = 0.0, derivative_filter_hz: float = 50.0) -> Any:
    """C(s) = kp + ki / s + kd s / (1 + s tau_d): the controller of ``exo_cli.control.kernel``
    (force error in N -> motor velocity reference in rad/s; the derivative through its
    first-order filter, tau_d = 1 / (2 pi f_d))."""
    c = _tf([kp, ki], [1.0, 0.0])
    if kd > 0.0:
        tau_d = 1.0 / (2 * math.pi * derivative_filter_hz)
        c = c + _tf([kd, 0.0], [tau_d, 1.0])
    return c


def _lag(w: float) -> Any:
    """1 / (1 + s / w); 1 when w is 0 or infinite (no filter)."""
    if w <= 0.0 or not math.isfinite(w):
        return _tf([1.0], [1.0])
    return _tf([1.0], [1.0 / w, 1.0])


def _pade(tau: float) -> Any:
    import control

    if tau <= 0.0:
        return _tf([1.0], [1.0])
    num, den = control.pade(tau, PADE_ORDER)
    return _tf(list(num), list(den))


#: the frequency grid (rad/s) of the exact open loop handed to ``control.stability_margins``
MARGIN_GRID_RAD_S = np.logspace(-2, 5, 3500)


def _ss(sys: Any) -> Any:
    """A state-space realisation, diagonally balanced (the companion form of a Pade delay has
    entries up to 1e21 and overflows the matrix exponential of a time response)."""
    import control
    from scipy.linalg import matrix_balance

    ss = control.ss(sys)
    if ss.nstates == 0:
        return ss
    _, (scale, _perm) = matrix_balance(ss.A, permute=False, separate=True)
    return control.ss(ss.A * scale[None, :] / scale[:, None], ss.B / scale[:, None], ss.C * scale[None, :], ss.D)


def _margins(response: np.ndarray, w: np.ndarray) -> tuple[float, float, float, float]:
    """(crossover rad/s, phase margin deg, gain margin dB, phase crossover rad/s) of the open
    loop ``response`` at ``w``; inf where the loop never crosses.

    The algorithm is python-control's ``stability_margins`` for frequency data (control 0.10,
    ``control/margins.py`` and ``FRD(smooth=True)``): an interpolating cubic parametric spline
    through Re L and Im L over w (``scipy.interpolate.splprep``, s = 0, weights 1 / (|L| + 0.001)),
    the sign changes of |L| - 1 and of angle(-L) on the grid (phase crossings only where Re L <= 0),
    each refined by Brent's method on the spline, and of several crossings the one nearest to
    |L| = 1 (gain margin) and the smallest |phase margin|. The same spline is evaluated here for
    all frequencies at once (python-control evaluates it one frequency at a time, and computes a
    stability margin this loop does not use: 0.37 s a call on the 3500-point grid against about
    5 ms); tests/control/test_loop_model.py checks that both give the same margins."""
    from scipy.interpolate import splev, splprep
    from scipy.optimize import brentq

    resp = np.asarray(response, dtype=complex).ravel()
    w = np.asarray(w, dtype=float).ravel()
    tck, _u = splprep(
        u=w, x=[resp.real, resp.imag], w=1.0 / (np.abs(resp) + 0.001), s=0.0, k=3 if w.size > 3 else w.size - 1
    )

    def at(x: np.ndarray | float) -> np.ndarray:
        re, im = splev(x, tck)
        out: np.ndarray = np.asarray(re) + 1j * np.asarray(im)
        return out

    grid = at(w)
    with np.errstate(all="ignore"):
        arg_grid = np.angle(-grid)
        idx = np.flatnonzero(np.diff(np.sign(arg_grid)))
        idx = idx[np.real(grid[idx]) <= 0]
        w180 = np.array([brentq(lambda x: float(np.angle(-at(x))), w[i], w[i + 1]) for i in idx])
        gm_all = 1.0 / np.abs(at(w180)) if w180.size else np.empty(0)
        idx = np.flatnonzero(np.diff(np.sign(np.abs(grid) - 1.0)))
        wc = np.array([brentq(lambda x: float(np.abs(at(x)) - 1.0), w[i], w[i + 1]) for i in idx])
        pm_all = np.remainder(np.angle(at(wc), deg=True), 360.0) - 180.0 if wc.size else np.empty(0)
        if gm_all.size and not np.isinf(gm_all).all():
            j = int(np.flatnonzero(np.abs(np.log(gm_all)) == np.min(np.abs(np.log(gm_all))))[0])
            gm, wpc = float(gm_all[j]), float(w180[j])
        else:
            gm, wpc = math.inf, math.nan
    if pm_all.size:
        j = int(np.flatnonzero(np.abs(pm_all) == np.min(np.abs(pm_all)))[0])
        pm, wgc = float(pm_all[j]), float(wc[j])
    else:
        pm, wgc = math.inf, math.nan
    gm_db = 20 * math.log10(gm) if np.isfinite(gm) and gm > 0 else math.inf
    return wgc, pm, gm_db, wpc


def build_loop(
    controller: Any,
    forward: Any,
    sensor: Any,
    forward_delay_s: float,
    feedback_delay_s: float,
    series_stiffness_n_per_m: float,
) -> LoopModel:
    """The loop from its parts (rational transfer functions and the two delays, in s)."""
    import control

    # state space for the interconnection: the Pade delays make the loop of order ~20, whose
    # polynomial coefficients span too many decades for transfer-function algebra
    fwd = _ss(controller) * _ss(forward) * _ss(_pade(forward_delay_s))
    back = _ss(sensor) * _ss(_pade(feedback_delay_s))
    open_loop = _ss(fwd * back)
    closed = _ss(control.feedback(open_loop, 1))
    closed_true = _ss(control.feedback(fwd, back))
    model = LoopModel(
        open_loop=open_loop,
        closed_loop=closed,
        crossover_rad_s=math.nan,
        phase_margin_deg=math.nan,
        gain_margin_db=math.nan,
        series_stiffness_n_per_m=series_stiffness_n_per_m,
        closed_loop_true=closed_true,
        phase_crossover_rad_s=math.nan,
        controller=controller,
        forward=forward,
        sensor=sensor,
        forward_delay_s=forward_delay_s,
        feedback_delay_s=feedback_delay_s,
    )
    w = MARGIN_GRID_RAD_S
    wc, pm, gm_db, w180 = _margins(open_loop_response(model, w), w)
    return replace(model, crossover_rad_s=wc, phase_margin_deg=pm, gain_margin_db=gm_db, phase_crossover_rad_s=w180)


def series_stiffness(cable_n_per_m: float, interface_n_per_m: float) -> float:
    """Cable and interface in series: 1 / (1 / k_b + 1 / k_i)."""
    return 1.0 / (1.0 / cable_n_per_m + 1.0 / interface_n_per_m)


def loop_from_design_inputs(
    d: PidDesignInputs,
    kp_rad_s_per_n: float,
    ki_rad_s2_per_n: float,
    kd_rad_per_n: float = 0.0,
    *,
    derivative_filter_hz: float = 50.0,
) -> LoopModel:
    """The designer's loop of ``tuning.py`` with these gains: G(s) = k_s (r_p / N) / s
    / (1 + s / w_v) / (1 + s / w_lp) exp(-s (delay + T / 2)), the delay split evenly between
    command and load cell (the open loop does not depend on the split; the true force does)."""
    ks = series_stiffness(d.cable_stiffness_n_per_m, d.interface_stiffness_n_per_m)
    forward = _tf([ks * d.pulley_radius_m / d.gear_ratio], [1.0, 0.0]) * _lag(2 * math.pi * d.velocity_bandwidth_hz)
    sensor = _lag(2 * math.pi * d.load_cell_filter_hz)
    return build_loop(
        pid_tf(kp_rad_s_per_n, ki_rad_s2_per_n, kd_rad_per_n, derivative_filter_hz),
        forward,
        sensor,
        0.5 * d.delay_s + 0.5 / d.rate_hz,
        0.5 * d.delay_s,
        ks,
    )


def interface_tangent_stiffness(params: SimParams, force_n: float) -> float:
    """The stiffening interface's tangent stiffness at ``force_n``: scale (k_low + a F)
    (``exo_cli.plant.sim.kernel.interface_force``, ``design/plant.md``)."""
    i = params.interface
    return i.stiffness_scale * (i.stiffness_low_n_per_m + i.stiffening_per_m * max(force_n, 0.0))


def plant_forward(params: SimParams, operating_force_n: float) -> tuple[Any, float]:
    """Velocity reference (rad/s) -> true force at the exoskeleton end (N) of the plant at
    ``operating_force_n``, and its static series stiffness (N/m).

    Cable (k_b) in series with the interface node (tangent stiffness k_i, damper c in parallel):
    force per cable length Z(s) = k_b (k_i + c s) / (k_i + k_b + c s). The drive's velocity PI
    (kp = J w_v / K_t, ki = kp w_v r, ``exo_cli.plant.sim.plant``) and its current loop (a
    first-order lag) drive the motor J dw/dt = K_t i - b w - (r_p/N)^2 Z(s)/s w (the cable's load),
    and the force is (r_p / N) Z(s) / s w.
    """
    import control

    m, d, c, i = params.motor, params.drive, params.cable, params.interface
    ki_n_per_m = interface_tangent_stiffness(params, operating_force_n)
    kb = c.stiffness_n_per_m
    damping = i.damping_n_s_per_m
    z = _tf([kb * damping, kb * ki_n_per_m], [damping, ki_n_per_m + kb])  # N per m of cable
    ratio = m.pulley_radius_m / m.gear_ratio  # cable m per motor rad
    integ = _tf([1.0], [1.0, 0.0])
    load = ratio**2 * z * integ  # N m of load torque per rad/s of motor speed
    mech = control.feedback(_tf([1.0], [m.inertia_kg_m2, m.viscous_nm_s_per_rad]), load)  # N m -> rad/s
    w_v = 2 * math.pi * d.velocity_bandwidth_hz
    kpv = m.inertia_kg_m2 * w_v / m.torque_constant_nm_per_a
    kiv = kpv * w_v * d.velocity_integral_ratio
    velocity_pi = _tf([kpv, kiv], [1.0, 0.0])
    current = _lag(2 * math.pi * d.current_bandwidth_hz)
    velocity_loop = control.feedback(velocity_pi * current * m.torque_constant_nm_per_a * mech, 1)
    forward = control.minreal(velocity_loop * ratio * z * integ, verbose=False)
    return forward, series_stiffness(kb, ki_n_per_m)


def design_inputs_for_plant(
    params: SimParams, rate_hz: float, operating_force_n: float, base: PidDesignInputs | None = None
) -> PidDesignInputs:
    """The design rule's inputs (``tuning.py``) read from a plant instead of assumed: its cable,
    its interface's tangent stiffness at ``operating_force_n`` (the stiffest point it will
    meet: the peak force), its transmission, velocity loop, load-cell filter (none: infinite)
    and both CAN delays; the phase-margin target and PI zero of ``base``."""
    base = base or PidDesignInputs()
    lp = params.load_cell.lowpass_hz
    return replace(
        base,
        cable_stiffness_n_per_m=params.cable.stiffness_n_per_m,
        interface_stiffness_n_per_m=interface_tangent_stiffness(params, operating_force_n),
        gear_ratio=params.motor.gear_ratio,
        pulley_radius_m=params.motor.pulley_radius_m,
        velocity_bandwidth_hz=params.drive.velocity_bandwidth_hz,
        load_cell_filter_hz=lp if lp > 0 else math.inf,
        delay_s=params.drive.can_delay_s + params.drive.sensor_delay_s,
        rate_hz=rate_hz,
    )


@dataclass(frozen=True)
class PlantParts:
    """The gain-independent parts of a plant's loop at one operating point: forward plant
    (velocity reference -> true force), load-cell filter, the two delays (s), static series
    stiffness (N/m). ``L(jw) = C(jw) * response(w)``: many gains are checked on one build."""

    forward: Any
    sensor: Any
    forward_delay_s: float
    feedback_delay_s: float
    series_stiffness_n_per_m: float

    def response(self, w_rad_s: np.ndarray) -> np.ndarray:
        """Everything of the open loop but the controller at ``w_rad_s``, exact delays."""
        w = np.asarray(w_rad_s, dtype=float)
        delay = np.exp(-1j * w * (self.forward_delay_s + self.feedback_delay_s))
        out: np.ndarray = _eval(self.forward, w) * _eval(self.sensor, w) * delay
        return out


def plant_parts(params: SimParams, rate_hz: float, operating_force_n: float) -> PlantParts:
    """The parts of the plant's loop (see :func:`loop_from_plant`)."""
    forward, ks = plant_forward(params, operating_force_n)
    lp = params.load_cell.lowpass_hz
    tick = 1.0 / rate_hz
    feedback_delay = params.drive.sensor_delay_s - (0.5 * tick if lp > 0 else 0.0)
    return PlantParts(
        forward=forward,
        sensor=_lag(2 * math.pi * lp),
        forward_delay_s=params.drive.can_delay_s + 0.5 * tick,
        feedback_delay_s=max(feedback_delay, 0.0),
        series_stiffness_n_per_m=ks,
    )


def loop_from_parts(parts: PlantParts, pid: PidConfig) -> LoopModel:
    """The loop of ``pid`` on a plant's parts."""
    return build_loop(
        pid_tf(pid.kp_rad_s_per_n, pid.ki_rad_s2_per_n, pid.kd_rad_per_n, pid.derivative_filter_hz),
        parts.forward,
        parts.sensor,
        parts.forward_delay_s,
        parts.feedback_delay_s,
        parts.series_stiffness_n_per_m,
    )


def margins_of_response(response: np.ndarray, w_rad_s: np.ndarray) -> tuple[float, float, float, float]:
    """(crossover rad/s, phase margin deg, gain margin dB, phase crossover rad/s) of an open
    loop's frequency response (``control.stability_margins``; inf where it never crosses)."""
    return _margins(response, w_rad_s)


def loop_from_plant(params: SimParams, pid: PidConfig, rate_hz: float, operating_force_n: float) -> LoopModel:
    """The loop of ``pid`` on the plant ``params`` at ``operating_force_n`` (see the module
    docstring for what is modelled). The command waits ``can_delay_s`` and half a tick (hold);
    the load cell comes back ``sensor_delay_s`` late, through the drive's filter (updated once
    per tick: it leads the continuous first-order filter by half a tick)."""
    return loop_from_parts(plant_parts(params, rate_hz, operating_force_n), pid)


def _eval(sys: Any, w: np.ndarray) -> np.ndarray:
    return np.asarray(sys(1j * w, warn_infinite=False), dtype=complex).reshape(w.shape)


def open_loop_response(model: LoopModel, w_rad_s: np.ndarray | float) -> np.ndarray:
    """L(j w) with the exact delays."""
    w = np.atleast_1d(np.asarray(w_rad_s, dtype=float))
    delay = np.exp(-1j * w * (model.forward_delay_s + model.feedback_delay_s))
    out: np.ndarray = _eval(model.controller, w) * _eval(model.forward, w) * _eval(model.sensor, w) * delay
    return out


def frequency_response(model: LoopModel, freq_hz: np.ndarray | float, signal: Signal = "measured") -> np.ndarray:
    """The closed loop at ``freq_hz`` with the exact delays: reference -> measured force
    (``signal="measured"``, the load cell as a trial records it) or -> true force."""
    w = 2 * math.pi * np.atleast_1d(np.asarray(freq_hz, dtype=float))
    c = _eval(model.controller, w)
    fwd = c * _eval(model.forward, w) * np.exp(-1j * w * model.forward_delay_s)
    back = _eval(model.sensor, w) * np.exp(-1j * w * model.feedback_delay_s)
    loop = fwd * back
    out: np.ndarray = (loop if signal == "measured" else fwd) / (1.0 + loop)
    return out


def step_response(model: LoopModel, t_s: np.ndarray, signal: Signal = "measured") -> np.ndarray:
    """The response to a unit step of the reference at t = 0 (measured or true force), on the
    Pade loop; ``t_s`` evenly spaced from 0."""
    import control

    t = np.asarray(t_s, dtype=float)
    sys = model.closed_loop if signal == "measured" else model.closed_loop_true
    res = control.step_response(sys, T=t)
    return np.asarray(res.outputs, dtype=float).reshape(t.shape)
