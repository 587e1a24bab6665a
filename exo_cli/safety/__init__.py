"""The plant-independent safety supervisor: every limit and timeout, one piece of code for the
simulated plant and the rig.

Layer (``.importlinter``, held by tests/test_layering.py): beside control and rig (independent
of both: the supervisor does not trust the controller), above stream and plant. May import:
stream, plant, protocol, plant_params, trial, config and the foundations; never control, rig,
run or above.
"""
