"""Surface EMG of the back extensors (design/emg.md): the montage lives in the protocol
(:mod:`exo_cli.protocol.schema`), :mod:`.process` is the processing pipeline, :mod:`.simulate`
the simulated subject's EMG, :mod:`.outcomes` and :mod:`.quality` what ``exo analyze`` reports,
:mod:`.predict` the model's predicted extensor-force reduction beside the measured EMG."""
