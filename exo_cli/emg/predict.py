"""The model's predicted extensor-force reduction beside the measured EMG (design/emg.md, last
section): for every cycle, the extensor force F_e of the corrected eq. 9 (models.md;
:func:`exo_cli.models.biomechanics.spine_loads`) from the *recorded* trunk angle and the load,
once with the recorded exoskeleton force (the load cell at the exo end, through the paper's
transmission, ratio 1) and once with zero assistance. Predicted reduction = 1 - mean(F_e,
assisted) / mean(F_e, unassisted), per phase (``flexion``, ``extension``, ``cycle``).

API (also for the study analysis, which compares predicted and measured per subject)::

    pred = predicted_reduction(time, trunk_angle, force, cycle, phase, body, cycle_ids)
    pred["cycles"][k]["cycle"]["reduction_pct"]      # per cycle and phase
    pred["file"]["extension"]["reduction_pct"]       # over all cycles' samples
    predicted_from_trial(trial)                      # the same from a loaded exo_cli.trial.reader.Trial
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from exo_cli.emg.outcomes import PHASES, reduction_pct
from exo_cli.models.biomechanics import exo_force_n, spine_loads
from exo_cli.models.params import BodyParams, Transmission

if TYPE_CHECKING:
    from exo_cli.trial.reader import Trial


def _phase_block(fa: NDArray[np.float64], fu: NDArray[np.float64], ph: NDArray[np.integer]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, codes in PHASES:
        m = np.isin(ph, codes)
        a = float(fa[m].mean()) if m.any() else None
        u = float(fu[m].mean()) if m.any() else None
        out[name] = {"fe_assisted_mean_n": a, "fe_unassisted_mean_n": u, "reduction_pct": reduction_pct(a, u)}
    return out


def predicted_reduction(
    time_s: NDArray[np.floating],
    trunk_angle_rad: NDArray[np.floating],
    force_n: NDArray[np.floating],
    cycle: NDArray[np.integer],
    phase: NDArray[np.integer],
    body: BodyParams,
    cycle_ids: Sequence[int] | None = None,
    transmission: Transmission | None = None,
) -> dict[str, Any]:
    """Per cycle and phase, and over all the cycles' samples (``file``): mean F_e with the
    recorded force and with none, and the predicted reduction in %."""
    theta = np.asarray(trunk_angle_rad, dtype=float)
    f = np.nan_to_num(np.asarray(force_n, dtype=float))
    cyc, ph = np.asarray(cycle), np.asarray(phase)
    ids = sorted({int(c) for c in cyc if c >= 0}) if cycle_ids is None else [int(c) for c in cycle_ids]
    inside = np.isin(cyc, ids) & np.isfinite(theta)
    f_exo = exo_force_n(f[inside], transmission or Transmission())
    fa = spine_loads(theta[inside], f_exo, body).erector_n
    fu = spine_loads(theta[inside], 0.0, body).erector_n
    ci, pi = cyc[inside], ph[inside]
    cycles = [{"cycle": k, **_phase_block(fa[ci == k], fu[ci == k], pi[ci == k])} for k in ids]
    return {
        "model": "corrected eq. 9 (design/models.md), recorded angle and load, F_exo = load-cell force",
        "cycles": cycles,
        "file": _phase_block(fa, fu, pi),
    }


def body_of(config_json: str | None, load_kg: float) -> BodyParams:
    """The subject's body (mass, height from the file's configuration) scaled as models.md's
    parameter set (:meth:`BodyParams.for_subject`); the default body when the file lacks it."""
    try:
        subj = json.loads(config_json or "{}").get("subject", {})
        return BodyParams.for_subject(float(subj["body_mass_kg"]), float(subj["height_m"]), load_mass_kg=load_kg)
    except (ValueError, KeyError, TypeError, AttributeError):
        return BodyParams.for_subject(load_mass_kg=load_kg)


def predicted_from_trial(trial: Trial, cycle_ids: Sequence[int] | None = None) -> dict[str, Any]:
    """:func:`predicted_reduction` of a loaded trial (its ``/signals``: time, trunk_angle, force,
    cycle, phase)."""
    s = trial.signals
    load = float(trial.attrs.get("load_kg", 0.0) or 0.0)
    body = body_of(trial.attrs.get("config_json"), load)
    return predicted_reduction(s["time"], s["trunk_angle"], s["force"], s["cycle"], s["phase"], body, cycle_ids)
