"""Outcomes of a study (design/study.md "Analysis"): names, and the tidy table built from the
trial files.

An outcome names a figure of ``exo analyze``'s JSON per cycle (``tracking.rmse_n``, ...;
design/metrics.md), of the models applied to the recorded trial (``model.*``: the L5/S1
compression and shear peaks and the extensor force of eq. 9-11, design/models.md, with and
without the recorded assistance), or an EMG outcome (``emg.mean_pct_mvc``, optionally
``@CHANNEL:phase``; design/emg.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import pandas as pd

    from exo_cli.study.folder import StudyState, TrialRecord

TRACKING = ("rmse_n", "mae_n", "max_abs_error_n", "bias_n", "peak_ref_n", "rmse_pct_peak")
HYSTERESIS = ("loop_area_an", "max_branch_gap_a", "branch_ratio")
#: per cycle, from exo_cli.models.biomechanics.replay_recorded (eq. 9-11 on the recorded trunk
#: angle and cable force, design/models.md): the assisted peaks, the mean extensor force with
#: and without the recorded assistance, and the predicted reduction of the extensor force
MODEL = (
    "l5s1_compression_peak_n",
    "l5s1_shear_peak_n",
    "extensor_force_peak_n",
    "extensor_force_mean_n",
    "extensor_force_mean_unassisted_n",
    "predicted_extensor_reduction_pct",
)
EMG = ("mean_pct_mvc", "peak_pct_mvc", "apdf_p10", "apdf_p50", "apdf_p90", "iemg_pct_mvc_s")
#: the same without an MVC recording, in microvolts (design/emg.md: never silently mixed)
EMG_UV = ("mean_uv", "peak_uv", "apdf_p10_uv", "apdf_p50_uv", "apdf_p90_uv", "iemg_uv_s")
PHASES = ("flexion", "extension", "cycle")
UNITS = {
    "rmse_n": "N",
    "mae_n": "N",
    "max_abs_error_n": "N",
    "bias_n": "N",
    "peak_ref_n": "N",
    "rmse_pct_peak": "%",
    "loop_area_an": "A N",
    "max_branch_gap_a": "A",
    "branch_ratio": "1",
    "l5s1_compression_peak_n": "N",
    "l5s1_shear_peak_n": "N",
    "extensor_force_peak_n": "N",
    "extensor_force_mean_n": "N",
    "extensor_force_mean_unassisted_n": "N",
    "predicted_extensor_reduction_pct": "%",
    "mean_pct_mvc": "%MVC",
    "peak_pct_mvc": "%MVC",
    "apdf_p10": "%MVC",
    "apdf_p50": "%MVC",
    "apdf_p90": "%MVC",
    "iemg_pct_mvc_s": "%MVC s",
}


def split_outcome(name: str) -> tuple[str, str, str | None, str | None]:
    """(family, figure, channel, phase) of ``emg.mean_pct_mvc@LT_L1_L:extension``."""
    base, _, where = name.partition("@")
    family, _, figure = base.partition(".")
    channel, phase = None, None
    if where:
        channel, _, ph = where.partition(":")
        phase = ph or None
    return family, figure, channel or None, phase


def check_outcome(name: str) -> str | None:
    """Why ``name`` is not an outcome, or None."""
    family, figure, channel, phase = split_outcome(name)
    known = {"tracking": TRACKING, "hysteresis": HYSTERESIS, "model": MODEL, "emg": EMG + EMG_UV}
    if family not in known:
        return f"the family must be one of {', '.join(known)}"
    if figure not in known[family]:
        return f"{family} has no figure {figure!r} (known: {', '.join(known[family])})"
    if (channel or phase) and family != "emg":
        return "only an EMG outcome names a channel and phase"
    if phase is not None and phase not in PHASES:
        return f"the phase must be one of {', '.join(PHASES)}"
    return None


TIDY_COLUMNS = (
    "subject",
    "session",
    "condition",
    "repetition",
    "run",
    "file",
    "cycle",
    "outcome",
    "channel",
    "phase",
    "value",
    "unit",
)


@dataclass
class TrialOutcomes:
    """What one complete trial file gave: tidy rows and, for the figures, the EMG envelopes."""

    rows: list[dict[str, Any]]
    notes: list[str]


def _model_rows(trial: Any, ids: Sequence[int]) -> list[tuple[int, str, float]]:
    """Per cycle: eq. 9-11 on the recorded trunk angle and cable force (design/models.md,
    exo_cli.models.biomechanics.replay_recorded), and the predicted extensor-force reduction
    (design/emg.md: 1 - mean F_e assisted / mean F_e unassisted over the cycle)."""
    import numpy as np

    from exo_cli.models.biomechanics import spine_loads
    from exo_cli.models.params import BodyParams, Transmission

    s = trial.signals
    load = float(trial.attrs.get("load_kg", 0.0) or 0.0)
    subj = trial.config.get("subject", {})
    try:
        body = BodyParams.for_subject(float(subj["body_mass_kg"]), float(subj["height_m"]), load_mass_kg=load)
    except (KeyError, TypeError, ValueError):
        body = BodyParams.for_subject(load_mass_kg=load)
    tr = Transmission()
    cyc = np.asarray(s["cycle"])
    theta = np.asarray(s["trunk_angle"], dtype=float)
    f_exo = tr.exo_force_per_tension * np.maximum(np.nan_to_num(np.asarray(s["force"], dtype=float)), 0.0)
    out: list[tuple[int, str, float]] = []
    for k in ids:
        m = (cyc == k) & np.isfinite(theta)
        if not m.any():
            continue
        with_ = spine_loads(theta[m], f_exo[m], body)
        without = spine_loads(theta[m], 0.0, body)
        fa, fu = float(with_.erector_n.mean()), float(without.erector_n.mean())
        out += [
            (k, "l5s1_compression_peak_n", float(with_.compression_n.max())),
            (k, "l5s1_shear_peak_n", float(np.abs(with_.shear_n).max())),
            (k, "extensor_force_peak_n", float(with_.erector_n.max())),
            (k, "extensor_force_mean_n", fa),
            (k, "extensor_force_mean_unassisted_n", fu),
            (k, "predicted_extensor_reduction_pct", 100.0 * (1.0 - fa / fu) if fu > 0 else float("nan")),
        ]
    return out


def trial_rows(record: TrialRecord, repetition: int, mvc_files: Sequence[Path]) -> TrialOutcomes:
    """The tidy rows of one complete task trial: every outcome family, every complete cycle."""
    from exo_cli.analysis.report import analyze_trials, load_trials

    trials, problems = load_trials([record.path], channels=None)
    if problems:  # the reason as text that can be written (a damaged attribute may hold undecodable bytes)
        reason = str(problems[0]["reason"]).encode("utf-8", "backslashreplace").decode("utf-8")
        return TrialOutcomes([], [f"{record.path.name}: {reason}"])
    trial = trials[0]
    doc = analyze_trials(trials)
    notes: list[str] = []
    emg_ok = False
    try:
        from exo_cli.emg.report import attach_emg

        attach_emg(doc, list(mvc_files) or None)
        emg_ok = True
    except ImportError:
        notes.append("EMG outcomes not computed: exo_cli.emg is not installed")
    except Exception as err:
        notes.append(
            f"{record.path.name}: EMG not analysed ({str(err).splitlines()[0] if str(err) else type(err).__name__})"
        )
    base = {
        "subject": record.subject,
        "session": record.session,
        "condition": record.condition,
        "repetition": repetition,
        "run": record.run,
        "file": str(record.path.relative_to(record.path.parents[2])),
    }
    rows: list[dict[str, Any]] = []

    def add(cycle: int, outcome: str, value: Any, unit: str, channel: str = "", phase: str = "") -> None:
        if value is None or isinstance(value, str):
            return
        rows.append(
            {
                **base,
                "cycle": cycle,
                "outcome": outcome,
                "channel": channel,
                "phase": phase,
                "value": float(value),
                "unit": unit,
            }
        )

    ids = []
    for c in doc["cycles"]:
        k = int(c["cycle"])
        ids.append(k)
        for key in TRACKING:
            add(k, f"tracking.{key}", c["tracking"].get(key), UNITS[key])
        for key in HYSTERESIS:
            add(k, f"hysteresis.{key}", c["hysteresis"].get(key), UNITS[key])
        emg = c.get("emg") if emg_ok else None
        if isinstance(emg, dict):
            for label, phases in emg.items():
                if not isinstance(phases, dict):
                    continue
                for phase, values in phases.items():
                    if not isinstance(values, dict):
                        continue
                    for name, v in values.items():
                        if name in EMG or name in EMG_UV:
                            add(k, f"emg.{name}", v, UNITS.get(name, "uV"), label, phase)
    for k, name, v in _model_rows(trial, ids):
        add(k, f"model.{name}", v, UNITS[name])
    return TrialOutcomes(rows, notes)


def tidy_table(state: StudyState) -> tuple[pd.DataFrame, list[str]]:
    """One row per subject x condition x cycle x outcome (x channel x phase for EMG), from
    every complete task trial of the study; the MVC trials of the subject's session normalise
    its EMG."""
    import pandas as pd

    reps = {r.row_id: r.repetition for r in state.plan.rows}
    rows: list[dict[str, Any]] = []
    notes: list[str] = []
    complete = [t for t in state.trials if t.status == "complete"]
    for t in complete:
        if t.condition == "mvc":
            continue
        mvc = [m.path for m in complete if m.condition == "mvc" and m.subject == t.subject and m.session == t.session]
        got = trial_rows(t, reps.get(t.row_id, 1), mvc)
        rows += got.rows
        notes += [n for n in got.notes if n not in notes]
    return pd.DataFrame(rows, columns=list(TIDY_COLUMNS)), notes


def select(table: pd.DataFrame, outcome: str) -> pd.DataFrame:
    """The rows of ``outcome`` (``emg.X`` without ``@``: every channel and phase; with it, one)."""
    family, figure, channel, phase = split_outcome(outcome)
    sel = table[table["outcome"] == f"{family}.{figure}"]
    if channel:
        sel = sel[sel["channel"] == channel]
    if phase:
        sel = sel[sel["phase"] == phase]
    return sel
