"""The design rule applied to a plant's parameters (``exo tune --plant-params``): the gains, and
their crossover and margins on the rule's model and on the plant's own loop, beside a
protocol's gains on the same plant. Pure: the caller reads the plant file and the protocol."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from exo_cli.control.loop_model import LoopModel, design_inputs_for_plant, loop_from_design_inputs, loop_from_plant
from exo_cli.control.tuning import PidDesign, PidDesignInputs, design_pid
from exo_cli.plant.sim.params import SimParams
from exo_cli.protocol.schema import PidConfig


@dataclass(frozen=True)
class PlantTuning:
    """The rule applied to a plant file's plant (what ``exo tune --plant-params`` computes)."""

    plant_path: Path
    params: SimParams
    operating_force_n: float
    inputs: PidDesignInputs
    design: PidDesign
    rule_loop: LoopModel  #: the tuned gains on the rule's own model
    plant_loop: LoopModel  #: the tuned gains on the plant's loop (python-control)
    protocol_loop: LoopModel | None  #: the protocol's gains on the same plant
    protocol_pid: PidConfig | None
    tuned_pid: PidConfig


def tune_on_plant(
    params: SimParams,
    plant_path: Path,
    rate_hz: float,
    operating_force_n: float,
    protocol_pid: PidConfig | None = None,
    base: PidDesignInputs | None = None,
) -> PlantTuning:
    """The design rule on the plant ``params`` (read from ``plant_path``) at
    ``operating_force_n``, and ``protocol_pid`` (a protocol's own gains) on the same plant; the
    tuned gains keep the rest of ``protocol_pid`` (filter, limits)."""
    d = design_inputs_for_plant(params, rate_hz, operating_force_n, base)
    r = design_pid(d)
    pid0 = protocol_pid or PidConfig()
    tuned = replace(
        pid0, kp_rad_s_per_n=r.kp_rad_s_per_n, ki_rad_s2_per_n=r.ki_rad_s2_per_n, kd_rad_per_n=r.kd_rad_per_n
    )
    return PlantTuning(
        plant_path=plant_path,
        params=params,
        operating_force_n=operating_force_n,
        inputs=d,
        design=r,
        rule_loop=loop_from_design_inputs(d, r.kp_rad_s_per_n, r.ki_rad_s2_per_n, r.kd_rad_per_n),
        plant_loop=loop_from_plant(params, tuned, rate_hz, operating_force_n),
        protocol_loop=loop_from_plant(params, pid0, rate_hz, operating_force_n) if protocol_pid is not None else None,
        protocol_pid=protocol_pid,
        tuned_pid=tuned,
    )
