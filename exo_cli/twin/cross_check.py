"""The load-cell cross-check's gain bounds a twin supports.

Why: the supervisor cross-checks the load cell against the force the motor current implies
(``exo_cli.safety.supervisor``: the signed implied force lies within [g_min F - f, g_max F + f]).
With the nameplate's bounds (``SafetyConfig.force_current_gain_*``: g from 0.40 to 2.5, design/plant.md's
whole range of capstan friction and gear losses) a load cell drifting down at 150 N/s on the nominal
plant was stopped only after 1.8 s, when the true cable force was 453 N, above the 300 N limit
the supervisor judges on the measured force. A twin tells g in each direction of motion to a few
per cent (``transmission_in`` = exp(mu Theta) / eta_d reeling in, ``transmission_out`` =
exp(-mu Theta) eta_b paying out: the same g, through the same nameplate current-to-force factor),
so the band can be narrowed to what this device does: the same fault was stopped after 0.6 s
at 282 N (benchmarks/cross_check.py).

The bounds are the interval ends of the identified transmissions, widened by the per-cycle
spread of the sheath bend (design/plant.md [E]: Theta +-20 % per cycle, which a twin's interval
over the mean of the cycles does not hold): g_max = hi(transmission_in) x exp(mu Theta v),
g_min = lo(transmission_out) / exp(mu Theta v). They only ever narrow the protocol's bounds
(never looser than ``SafetyConfig``'s), and the bare ratio bounds follow them (1 / g). The motor
friction allowance stays the protocol's: its top of plant.md's range costs little here (0.59 s
against 0.54 s with the twin's Coulomb friction) and keeps low-force reel-in from false stops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from exo_cli.plant.sim.params import SimParams
from exo_cli.protocol.gains import CROSS_CHECK_KEYS
from exo_cli.protocol.schema import SafetyConfig
from exo_cli.twin.plantfile import PlantFile


@dataclass(frozen=True)
class CrossCheckBounds:
    """The cross-check's bounds (``SafetyConfig`` names without the ``force_current_`` prefix),
    and the per-cycle spread factor they were widened by."""

    gain_max: float
    gain_min: float
    ratio_min: float
    ratio_max: float
    spread: float

    def safety_values(self) -> dict[str, float]:
        """The ``[safety]`` keys (``protocol.gains.CROSS_CHECK_KEYS``) and values."""
        return {k: getattr(self, k.removeprefix("force_current_")) for k in CROSS_CHECK_KEYS}


def cross_check_bounds(pf: PlantFile, safety: SafetyConfig) -> CrossCheckBounds | None:
    """The bounds ``pf`` supports, never looser than ``safety``'s; None when the plant file does
    not tell both transmissions with an interval (an open-loop twin's paying-out branch, say)."""
    t_in, t_out = pf.lumped.get("transmission_in"), pf.lumped.get("transmission_out")
    if t_in is None or t_out is None:
        return None
    ends = (t_in.ci95_low, t_in.ci95_high, t_out.ci95_low, t_out.ci95_high)
    if any(e is None for e in ends):
        return None
    in_low, in_high, out_low, out_high = (float(e) for e in ends)  # type: ignore[arg-type]
    # reeling in, the chain loses force (exp(mu Theta) / eta_d > 1); paying out it gains it
    # (exp(-mu Theta) eta_b < 1): intervals that say otherwise are not this device's
    if not (in_low > 1.0 and out_low > 0.0 and out_high < 1.0):
        return None
    params = pf.sim_params()
    mu_theta = params.cable.mu * params.cable.sheath_bend_rad
    # a twin holds the per-cycle spread at zero (a replay is the mean plant): plant.md's then
    variation = params.cable.sheath_bend_cycle_variation or SimParams().cable.sheath_bend_cycle_variation
    spread = math.exp(mu_theta * variation)
    gain_max = min(safety.force_current_gain_max, in_high * spread)
    gain_min = max(safety.force_current_gain_min, out_low / spread)
    return CrossCheckBounds(
        gain_max=gain_max,
        gain_min=gain_min,
        ratio_min=max(safety.force_current_ratio_min, 1.0 / gain_max),
        ratio_max=min(safety.force_current_ratio_max, 1.0 / gain_min),
        spread=spread,
    )
