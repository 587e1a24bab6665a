"""What the designed force loop predicts for a bench trial, to overlay on the measurement.

Two predictions, both closed loop from force reference to force (:mod:`exo_cli.control.loop_model`,
python-control), with the trial's own PID gains and control rate:

- ``design``: the loop of ``exo tune``'s design rule (:class:`~exo_cli.control.tuning.PidDesignInputs`:
  the designer's assumptions about the plant, the stiffest wearer expected);
- ``plant``: the loop linearised on a plant's parameters at the bench bias force: an identified
  plant file (``exo-plant/1``, ``--plant-params``) when one is given, else, for a simulated
  trial, the simulated plant's own parameters as its file records them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from exo_cli.analysis.bench import bench_reference

if TYPE_CHECKING:
    from exo_cli.trial.reader import Trial


@dataclass
class Prediction:
    """One predicted closed loop: its label, H(f) at ``freq_hz`` and its unit-step response."""

    source: str
    label: str
    freq_hz: NDArray[np.float64]
    h: NDArray[np.complex128]
    t_s: NDArray[np.float64]
    step: NDArray[np.float64]


def loop_model_available() -> bool:
    """True when python-control (behind :mod:`exo_cli.control.loop_model`) can be imported."""
    try:
        import control  # noqa: F401
    except ImportError:
        return False
    return True


def load_plant_params(path: str | Path) -> Any:
    """The simulated-plant parameters of an identified plant file (``exo-plant/1``,
    :mod:`exo_cli.twin.plantfile`); ConfigError (one sentence, exit 2) for a bad file."""
    from exo_cli.twin.plantfile import load_plant_file

    return load_plant_file(path).sim_params(str(path))


def _config(trial: Trial) -> dict[str, Any]:
    import json

    raw = trial.attrs.get("config_json")
    try:
        cfg = json.loads(raw) if isinstance(raw, str) else {}
    except ValueError:
        cfg = {}
    return cfg if isinstance(cfg, dict) else {}


def trial_pid(trial: Trial) -> Any:
    """The trial's validated PID configuration (its protocol's ``[controller.pid]``)."""
    from exo_cli.config import from_mapping
    from exo_cli.protocol.schema import PidConfig

    pid = _config(trial).get("protocol", {}).get("controller", {}).get("pid", {})
    return from_mapping(PidConfig, pid, source=str(trial.path), where="controller.pid")


def trial_sim_params(trial: Trial) -> Any:
    """The simulated plant's parameters a sim trial recorded (None for a rig trial)."""
    from exo_cli.config import from_mapping
    from exo_cli.plant.sim.params import SimParams

    if str(trial.attrs.get("plant", "")) != "sim":
        return None
    params = _config(trial).get("plant", {}).get("params")
    if not isinstance(params, dict):
        return None
    return from_mapping(SimParams, params, source=str(trial.path), where="plant.params")


def predict(
    trial: Trial,
    freq_hz: NDArray[np.float64],
    t_s: NDArray[np.float64],
    plant_params: str | Path | None = None,
) -> list[Prediction]:
    """The design and plant predictions for ``trial`` (see the module docstring)."""
    from exo_cli.control import loop_model as lm
    from exo_cli.control.tuning import PidDesignInputs

    rate_hz = float(trial.attrs.get("rate_hz", 1000.0) or 1000.0)
    pid = trial_pid(trial)
    ref = bench_reference(trial.attrs.get("config_json"))
    bias = float(ref.get("bias_n", 80.0))
    out = []
    design = lm.loop_from_design_inputs(
        PidDesignInputs(rate_hz=rate_hz), pid.kp_rad_s_per_n, pid.ki_rad_s2_per_n, pid.kd_rad_per_n
    )
    out.append(
        Prediction(
            "design",
            "designed loop (exo tune's model, stiffest wearer)",
            freq_hz,
            lm.frequency_response(design, freq_hz),
            t_s,
            lm.step_response(design, t_s),
        )
    )
    if plant_params is not None:
        params = load_plant_params(plant_params)
        label = f"loop model, identified plant ({Path(plant_params).name})"
    else:
        params = trial_sim_params(trial)
        label = "loop model, simulated plant"
    if params is not None:
        model = lm.loop_from_plant(params, pid, rate_hz, bias)
        out.append(
            Prediction(
                "plant",
                f"{label}, at {bias:g} N",
                freq_hz,
                lm.frequency_response(model, freq_hz),
                t_s,
                lm.step_response(model, t_s),
            )
        )
    return out
