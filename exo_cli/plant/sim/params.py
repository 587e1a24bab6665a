"""Parameters of the simulated plant: the schema lives in :mod:`exo_cli.plant_params` (the
protocol reads it too, and must not depend on the simulator); re-exported here for the plant's
own modules and older imports."""

from __future__ import annotations

from exo_cli.plant_params import (
    YU_RAL_2019,
    YU_TMECH_2020,
    CableParams,
    DriveParams,
    ImuParams,
    IntegrationParams,
    InterfaceParams,
    LoadCellParams,
    MotorParams,
    SimParams,
    plant_spread,
    resolve_sim_params,
)

__all__ = [
    "YU_RAL_2019",
    "YU_TMECH_2020",
    "CableParams",
    "DriveParams",
    "ImuParams",
    "IntegrationParams",
    "InterfaceParams",
    "LoadCellParams",
    "MotorParams",
    "SimParams",
    "plant_spread",
    "resolve_sim_params",
]
