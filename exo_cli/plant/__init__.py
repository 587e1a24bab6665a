"""Plants the controller can drive: the interface (:mod:`.base`) and the simulated plant
(:mod:`.sim`). The real rig's driver lives in :mod:`exo_cli.rig` behind the same interface."""
