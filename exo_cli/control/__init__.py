"""The controller: virtual impedance (paper eq. 12-14) and the PID force loop, batched.

It sees a plant only through the sensor and command arrays of :mod:`exo_cli.plant.base`.

Layer (``.importlinter``, held by tests/test_layering.py): beside safety and rig (independent of
both), above stream and plant. May import: stream, plant, protocol, plant_params, trial, config
and the foundations; never safety, rig, run or above. (One known exception, ``plant_tuning``
reading a twin's plant file, is listed in ``.importlinter``.)
"""
