"""What counts as identified (``design/digital-twin.md``, "The plant file"): a value whose 95 %
interval spans more than a factor of 2, or whose estimate lies outside ``design/plant.md``'s range
for it, is not identified. The plant file then keeps the nominal value, or the one the rig file
states (its load-cell amplifier's filter and noise, ``[load_cell]`` of the rig file), and says
why, with the estimate and the interval it rejected.

Pure functions; :mod:`exo_cli.twin.identify` applies them to its estimates as they are found, so
that what follows a rejected value (the regressions that use the load cell's filter, the
refinement) starts from the value the plant file keeps.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

#: the widest 95 % interval (its high end over its low end) of a value taken as identified
MAX_SPAN = 2.0


@dataclass(frozen=True)
class Rejected:
    """A value not identified: why, what was rejected, and what the plant file keeps instead."""

    reason: str
    estimate: float
    ci: tuple[float, float]
    kept: float
    kept_from: str  #: "nominal" or "the rig file's stated value"

    def method(self) -> str:
        """The plant file's ``method`` of the value kept."""
        lo, hi = self.ci
        return (
            f"not identified: {self.reason} (rejected: estimate {self.estimate:.4g}, 95 % interval "
            f"[{lo:.4g}, {hi:.4g}]); {self.kept_from} {self.kept:.4g} kept"
        )


def why_not_identified(estimate: float, ci: tuple[float, float], plant_range: tuple[float, float] | None) -> str:
    """The reason a value is not identified, or "" when it is (see the module docstring)."""
    lo, hi = ci
    if not (math.isfinite(estimate) and math.isfinite(lo) and math.isfinite(hi)):
        return "the recordings give no finite estimate and interval"
    if lo <= 0.0:
        return "its 95 % interval reaches zero"
    if hi / lo > MAX_SPAN:
        return f"its 95 % interval spans a factor of {hi / lo:.1f} (more than {MAX_SPAN:g})"
    if plant_range is not None and not plant_range[0] <= estimate <= plant_range[1]:
        return f"the estimate lies outside design/plant.md's range {plant_range[0]:.4g}-{plant_range[1]:.4g}"
    return ""


def screen(
    estimate: float,
    ci: tuple[float, float],
    plant_range: tuple[float, float] | None,
    nominal: float,
    stated: float | None = None,
) -> Rejected | None:
    """None when the value is identified, else what the plant file keeps (``stated`` when the rig
    file states it, else ``nominal``) and why."""
    reason = why_not_identified(estimate, ci, plant_range)
    if not reason:
        return None
    if stated is not None:
        return Rejected(reason, estimate, ci, stated, "the rig file's stated value")
    return Rejected(reason, estimate, ci, nominal, "nominal")


#: the rig file's [load_cell] keys that state the amplifier (``exo_cli.rig.daq.LoadCellConfig``;
#: 0 = not stated) and the identification's names for them
STATED_LOAD_CELL = {"lowpass_hz": "lowpass_hz", "noise_rms_n": "noise_rms_n"}


def stated_load_cell(attrs: Mapping[str, Any]) -> dict[str, float]:
    """What a rig recording's rig file states about its load-cell amplifier (``config_json``'s
    ``plant.rig.load_cell``, written from the rig file: a description of the device, not the
    simulated plant's answer), by identification name; empty when nothing is stated or the
    file is not a rig recording."""
    if str(attrs.get("plant", "")) != "rig":
        return {}
    try:
        cfg = json.loads(str(attrs.get("config_json", "{}")))
        lc = cfg.get("plant", {}).get("rig", {}).get("load_cell", {})
    except (ValueError, AttributeError):
        return {}
    out: dict[str, float] = {}
    if not isinstance(lc, Mapping):
        return out
    for key, name in STATED_LOAD_CELL.items():
        v = lc.get(key)
        if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0:
            out[name] = float(v)
    return out
