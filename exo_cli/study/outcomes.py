"""Outcomes of a study (design/study.md "Analysis"): names, and the tidy table built from the
trial files.

An outcome names a figure of ``exo analyze``'s JSON per cycle (``tracking.rmse_n``, ...;
design/metrics.md), of the models applied to the recorded trial (``model.*``: the L5/S1
compression and shear peaks and the extensor force of eq. 9-11, design/models.md, with and
without the recorded assistance), or an EMG outcome (``emg.mean_pct_mvc``, optionally
``@CHANNEL:phase``; design/emg.md).
"""

from __future__ import annotations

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
    known = {"tracking": TRACKING, "hysteresis": HYSTERESIS, "model": MODEL, "emg": EMG}
    if family not in known:
        return f"the family must be one of {', '.join(known)}"
    if figure not in known[family]:
        return f"{family} has no figure {figure!r} (known: {', '.join(known[family])})"
    if (channel or phase) and family != "emg":
        return "only an EMG outcome names a channel and phase"
    if phase is not None and phase not in PHASES:
        return f"the phase must be one of {', '.join(PHASES)}"
    return None
