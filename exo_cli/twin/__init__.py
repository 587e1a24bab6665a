"""The digital twin (``design/digital-twin.md``): a plant identified from recorded trials, the
``exo-plant/1`` file that holds it, and the replay of a recorded trial on it.

Layer (``.importlinter``, held by tests/test_layering.py): above run, below models. May import:
run, control, safety, rig, stream, plant, protocol, trial, config and the foundations; never
analysis, models or anything above.
"""
