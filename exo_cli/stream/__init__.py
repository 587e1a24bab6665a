"""Live data out of a running trial: the LSL outlet (:mod:`exo_cli.stream.lsl`), the shared
clock (:mod:`exo_cli.stream.clock`) and the live scope of ``exo watch``
(:mod:`exo_cli.stream.watch`). pylsl is optional (``pip install 'exo-cli[stream]'``).

Layer (``.importlinter``, held by tests/test_layering.py): below control, safety and rig, above
plant. May import: plant, protocol, plant_params, trial, config and the foundations; never rig,
run or above.
"""
