"""Running a trial: the control loop (:mod:`.loop`), its clocks (:mod:`.clock`), the upright
tare (:mod:`.tare`) and a whole session built from a protocol (:mod:`.session`).

Layer (``.importlinter``, held by tests/test_layering.py): above control, safety, rig and plant;
below twin. May import: control, safety, rig, stream, plant, protocol, plant_params, trial,
config and the foundations; never twin or above.
"""
