"""The design rule for the PID force-loop gains (stated, not tuned to a number).

Model of the loop at the design operating point (``design/plant.md``): the drive's velocity loop
makes the motor a velocity source, so the force at the exoskeleton end integrates the cable speed
through the series stiffness k_s of cable and interface,

    G(s) = k_s (r_p / N) / s * 1 / (1 + s / w_v) * 1 / (1 + s / w_lp) * exp(-s tau),

with w_v the velocity-loop bandwidth, w_lp the load-cell filter and tau the transport delay plus
half a control period (zero-order hold). The rule: a PI controller C = kp (1 + w_i / s) with its
zero at ``integral_ratio`` times the crossover, no derivative (the plant already has the
integrator; a derivative would only amplify load-cell noise), and the crossover w_c placed at
the highest frequency that leaves the required phase margin at the *stiffest* operating point
the device will meet: the peak force (where the stiffening interface gives the largest loop
gain) on the stiffest wearer expected (interface stiffness x2, ``design/plant.md``). Softer
wearers and lower forces give a slower loop with more margin, never less.

:mod:`exo_cli.control.loop_model` builds this loop in python-control (its crossover and margins
agree with these, tests/control/test_loop_model.py) and the plant's own loop, where the
interface's damper (left out here) stiffens the interface above a few hertz; ``exo tune
--plant-params`` applies the rule to a plant file (its stiffness at the operating force).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from scipy.optimize import brentq

from exo_cli.config import param


@dataclass(frozen=True)
class PidDesignInputs:
    """What the designer assumes about the plant (engineering estimates, not the plant's
    actual parameters: the controller never reads those)."""

    cable_stiffness_n_per_m: float = param(40_000.0, "[E] design/plant.md k_b 40 N/mm", unit="N/m", gt=0)
    interface_stiffness_n_per_m: float = param(
        30_000.0,
        "[L]+[E] the stiffest wearer expected: 15 N/mm near 200 N (10-20 N/mm) x2 (subjects vary x0.5-x2)",
        unit="N/m",
        gt=0,
    )
    gear_ratio: float = param(36.0, "[P] Sec. VI", unit="1", gt=0)
    pulley_radius_m: float = param(0.05, "[P] Sec. VI", unit="m", gt=0)
    velocity_bandwidth_hz: float = param(100.0, "[E] drive velocity loop 50-200 Hz", unit="Hz", gt=0)
    load_cell_filter_hz: float = param(30.0, "[E] drive's load-cell low-pass 20-50 Hz", unit="Hz", gt=0)
    delay_s: float = param(0.003, "[E] CAN transport 1-2 ms each way: command out, load cell back", unit="s", ge=0)
    rate_hz: float = param(1000.0, "[P] control rate", unit="Hz", gt=0)
    phase_margin_deg: float = param(60.0, "design target", unit="deg", gt=10, lt=89)
    integral_ratio: float = param(0.25, "PI zero at this fraction of the crossover", unit="1", ge=0, lt=1)


@dataclass(frozen=True)
class PidDesign:
    kp_rad_s_per_n: float
    ki_rad_s2_per_n: float
    kd_rad_per_n: float
    crossover_rad_s: float
    phase_margin_deg: float
    gain_margin_db: float
    series_stiffness_n_per_m: float


def _lags(w: float, d: PidDesignInputs) -> tuple[float, float]:
    """Magnitude and phase (rad, negative) of everything but the integrator and kp at w."""
    wv = 2 * math.pi * d.velocity_bandwidth_hz
    wlp = 2 * math.pi * d.load_cell_filter_hz
    tau = d.delay_s + 0.5 / d.rate_hz
    mag = 1 / math.hypot(1, w / wv) / math.hypot(1, w / wlp)
    phase = -math.atan(w / wv) - math.atan(w / wlp) - w * tau
    return mag, phase


def design_pid(d: PidDesignInputs | None = None) -> PidDesign:
    """Gains from the rule above, with the achieved crossover and margins."""
    d = d or PidDesignInputs()
    ks = 1.0 / (1.0 / d.cable_stiffness_n_per_m + 1.0 / d.interface_stiffness_n_per_m)
    g0 = ks * d.pulley_radius_m / d.gear_ratio  # N per (rad/s * s): the integrator's gain
    target = math.radians(d.phase_margin_deg)

    def margin(w: float) -> float:
        _, ph = _lags(w, d)
        pi_phase = -math.atan(d.integral_ratio)  # C = kp (1 + w_i/s), w_i = ratio * w_c
        return math.pi + (-math.pi / 2 + ph + pi_phase) - target

    wc = float(brentq(margin, 1e-3, 5000.0))
    mag, _ = _lags(wc, d)
    kp = wc / (g0 * mag * math.hypot(1.0, d.integral_ratio))
    ki = kp * d.integral_ratio * wc

    # gain margin: where the open-loop phase reaches -180 deg
    def phase180(w: float) -> float:
        _, ph = _lags(w, d)
        return -math.pi / 2 + ph - math.atan(d.integral_ratio * wc / w) + math.pi

    w180 = float(brentq(phase180, wc, 1e5))
    mag180, _ = _lags(w180, d)
    loop = kp * math.hypot(1.0, d.integral_ratio * wc / w180) * g0 * mag180 / w180
    return PidDesign(
        kp_rad_s_per_n=kp,
        ki_rad_s2_per_n=ki,
        kd_rad_per_n=0.0,
        crossover_rad_s=wc,
        phase_margin_deg=d.phase_margin_deg,
        gain_margin_db=-20 * math.log10(loop),
        series_stiffness_n_per_m=ks,
    )
