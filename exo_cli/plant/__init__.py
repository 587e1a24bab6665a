"""Plants the controller can drive: the interface (:mod:`.base`) and the simulated plant
(:mod:`.sim`). The real rig's driver lives in :mod:`exo_cli.rig` behind the same interface.

Layer (``.importlinter``, held by tests/test_layering.py): below control, safety, rig and
stream; above protocol. May import: protocol, plant_params, trial, config and the foundations;
never control, safety, rig, run or above.
"""
