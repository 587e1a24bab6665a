"""Studies (design/study.md): subjects x conditions in a counterbalanced plan, run trial by
trial into a BIDS-inspired folder whose files are the truth, and analysed as a whole with
repeated-measures statistics. Subjects are codes, never names.

Layer (``.importlinter``, held by tests/test_layering.py): above run, below cli. May import:
reproduce's and figures' layers down (run, twin, analysis, emg, rig, safety, protocol, trial,
config and below); never cli.
"""
