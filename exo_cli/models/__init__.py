"""The paper's models (Sec. III-IV): kinematics (eq. 1-3), kinetics (eq. 4-8) and the L5/S1
biomechanics (eq. 9-11), with the corrections and flags of ``design/models.md``.

Modules: :mod:`.params` (parameter sets with sources), :mod:`.kinematics`, :mod:`.kinetics`,
:mod:`.biomechanics`, :mod:`.report` (results beside the paper's values).

Layer (``.importlinter``, held by tests/test_layering.py): below analysis and emg, above twin.
May import: twin, run and everything below them (today: errors and resources alone); never
analysis, emg or anything above.
"""
