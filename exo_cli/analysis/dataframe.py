"""A trial as a pandas DataFrame, for notebooks: one row per control tick, one column per
``/signals`` channel (``/truth`` channels prefixed ``truth_``), metadata in ``df.attrs``.

The metric functions (``rmse_n(df)``, ``linearity_metrics(df)``, ``hysteresis_metrics(df)``,
``cycle_mean_sd(df, "force")``, ...) read the columns they need and use the rows inside complete
cycles (``df.attrs["complete_cycles"]``), exactly as ``exo analyze`` does.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from exo_cli.analysis.cycles import complete_cycles
from exo_cli.analysis.linearity import design_stiffness

if TYPE_CHECKING:
    import pandas as pd

    from exo_cli.trial.reader import Trial


def stop_tick(trial: Trial) -> int | None:
    """The tick at which an aborted trial stopped: its last event's tick (None otherwise)."""
    if trial.status != "aborted" or not trial.events:
        return None
    return int(trial.events[-1].tick)


def trial_to_dataframe(trial: Trial, *, truth: bool = True) -> pd.DataFrame:
    """A loaded :class:`~exo_cli.trial.reader.Trial` as a DataFrame (see the module docstring).

    ``df.attrs`` holds the root attributes, ``path``, ``config`` (the parsed resolved config),
    ``complete_cycles`` / ``incomplete_cycles``, ``design_stiffness_n``, ``events`` (list of
    dicts) and ``units`` (column -> unit)."""
    import pandas as pd

    from exo_cli.trial.schema import SIGNALS, TRUTH

    units = {c.name: c.unit for c in SIGNALS}
    data: dict[str, Any] = dict(trial.signals)
    if truth and trial.truth:
        truth_units = {c.name: c.unit for c in TRUTH}
        for key, arr in trial.truth.items():
            data[f"truth_{key}"] = arr
            units[f"truth_{key}"] = truth_units.get(key, "")
    df = pd.DataFrame(data)
    attrs: dict[str, Any] = dict(trial.attrs)
    try:
        attrs["config"] = trial.config
    except ValueError:
        attrs["config"] = None
    complete, incomplete = complete_cycles(trial.signals["cycle"], trial.status, stop_tick(trial))
    stiffness, note = design_stiffness(attrs["config"])
    attrs.update(
        path=str(trial.path),
        complete_cycles=complete,
        incomplete_cycles=incomplete,
        design_stiffness_n=stiffness,
        design_stiffness_note=note,
        events=[{"time_s": e.time_s, "tick": e.tick, "kind": e.kind, "message": e.message} for e in trial.events],
        units={k: v for k, v in units.items() if k in df.columns},
    )
    df.attrs.update(attrs)
    return df


def load_dataframe(path: str | Path, *, truth: bool = True) -> pd.DataFrame:
    """Load an ``exo-trial/1`` file into a DataFrame with its metadata in ``df.attrs``.

    Raises :class:`exo_cli.errors.TrialFileError` (one sentence) for anything else."""
    from exo_cli.trial.reader import load_trial

    return trial_to_dataframe(load_trial(path, truth=truth), truth=truth)
