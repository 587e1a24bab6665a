"""The real rig behind the plant interface: the motor drive over CAN, the trunk IMU over a
serial line, the load cell from the drive (``design/rig-interface.md``), and an emulator that
speaks the same wire protocol with the simulated plant inside.

Nothing is imported here: python-can, cantools and pyserial load only when a rig module is
imported (``exo --help`` stays fast).

Layer (``.importlinter``, held by tests/test_layering.py): beside control and safety
(independent of both), above stream and plant. May import: stream, plant, protocol,
plant_params, trial, config and the foundations; never control, safety, run or above.
"""
