"""The paper's results from trial files: every number of ``design/metrics.md``.

Pure functions on numpy arrays, each also callable on a trial DataFrame from
:func:`load_dataframe` (then over the samples inside complete cycles)::

    from exo_cli import analysis as xa

    df = xa.load_dataframe("S1.h5")
    xa.rmse_n(df)                       # N, paper Fig. 13: 6.63 N
    xa.linearity_metrics(df)            # Fig. 12: slope, intercept, R^2 of force on sin(theta)
    xa.hysteresis_metrics(df)           # Fig. 11: loop area, branch gap, higher branch
    doc = xa.analyze_files(["trials/"])  # the exo-analysis/1 document of `exo analyze --json`
    xa.xdf_on_trial_time("lab.xdf", "S1.h5")  # an LSL recording's streams on the trial's time

Layer (``.importlinter``, held by tests/test_layering.py): beside emg (the two may import each
other), above models and twin. May import: emg, models, twin, run and everything below them;
never io, sweep, figures, reproduce, study or cli. (One known exception,
``sensitivity`` naming a sweep's table type, is listed in ``.importlinter``.)
"""

from exo_cli.analysis._common import ANALYSIS_CHANNELS
from exo_cli.analysis.cycles import (
    N_POINTS,
    complete_cycles,
    cycle_mean_sd,
    cycle_spans,
    mean_sd,
    resample_cycle,
    resample_cycles,
    select_cycles,
    split_cycles,
)
from exo_cli.analysis.dataframe import load_dataframe, trial_to_dataframe
from exo_cli.analysis.health import timing_summary, trial_health
from exo_cli.analysis.hysteresis import (
    N_BINS,
    SMOOTH_WINDOW_S,
    aggregate_hysteresis,
    branch_bins,
    branch_labels,
    cycle_hysteresis,
    hysteresis_metrics,
    loop_area_an,
    savgol_derivative,
)
from exo_cli.analysis.linearity import (
    PAPER_STIFFNESS_N,
    LineFit,
    design_stiffness,
    fit_line,
    linearity_metrics,
    spring_fit,
)
from exo_cli.analysis.report import (
    CYCLE_COLUMNS,
    NUMBA_MIN_FILES,
    SCHEMA,
    PreparedTrial,
    analyze_files,
    analyze_trials,
    cycle_rows,
    cycle_table,
    expand_paths,
    iter_trials,
    load_trials,
    prepare_trial,
)
from exo_cli.analysis.tracking import (
    bias_n,
    mae_n,
    max_abs_error_n,
    peak_ref_n,
    rmse_law_n,
    rmse_n,
    rmse_pct_peak,
    tracking_error,
    tracking_metrics,
)
from exo_cli.analysis.xdf import xdf_on_trial_time

__all__ = [
    "ANALYSIS_CHANNELS",
    "CYCLE_COLUMNS",
    "NUMBA_MIN_FILES",
    "N_BINS",
    "N_POINTS",
    "PAPER_STIFFNESS_N",
    "SCHEMA",
    "SMOOTH_WINDOW_S",
    "LineFit",
    "PreparedTrial",
    "aggregate_hysteresis",
    "analyze_files",
    "analyze_trials",
    "bias_n",
    "branch_bins",
    "branch_labels",
    "complete_cycles",
    "cycle_hysteresis",
    "cycle_mean_sd",
    "cycle_rows",
    "cycle_spans",
    "cycle_table",
    "design_stiffness",
    "expand_paths",
    "fit_line",
    "hysteresis_metrics",
    "iter_trials",
    "linearity_metrics",
    "load_dataframe",
    "load_trials",
    "loop_area_an",
    "mae_n",
    "max_abs_error_n",
    "mean_sd",
    "peak_ref_n",
    "prepare_trial",
    "resample_cycle",
    "resample_cycles",
    "rmse_law_n",
    "rmse_n",
    "rmse_pct_peak",
    "savgol_derivative",
    "select_cycles",
    "split_cycles",
    "spring_fit",
    "timing_summary",
    "tracking_error",
    "tracking_metrics",
    "trial_health",
    "trial_to_dataframe",
    "xdf_on_trial_time",
]
