"""Live data out of a running trial: the LSL outlet (:mod:`exo_cli.stream.lsl`), the shared
clock (:mod:`exo_cli.stream.clock`) and the live scope of ``exo watch``
(:mod:`exo_cli.stream.watch`). pylsl is optional (``pip install 'exo-cli[stream]'``)."""
