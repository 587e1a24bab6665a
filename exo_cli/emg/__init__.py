"""Surface EMG of the back extensors (design/emg.md): the montage lives in the protocol
(:mod:`exo_cli.protocol.schema`), :mod:`.process` is the processing pipeline, :mod:`.simulate`
the simulated subject's EMG, :mod:`.outcomes` and :mod:`.quality` what ``exo analyze`` reports,
:mod:`.predict` the model's predicted extensor-force reduction beside the measured EMG.

Layer (``.importlinter``, held by tests/test_layering.py): beside analysis (the two may import
each other), above models and twin. May import: analysis, models, twin, run and everything below
them; never io, sweep, figures, study or cli.
"""
