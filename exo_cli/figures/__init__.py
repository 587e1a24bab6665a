"""The paper's figures, each one small function registered by name (see :mod:`.registry`).

Layer (``.importlinter``, held by tests/test_layering.py): below cli, study and reproduce. May
import: sweep, io, analysis, emg, models, twin, run and everything below them; never cli, study
or reproduce.
"""
