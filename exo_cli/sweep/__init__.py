"""Sweeps: thousands of simulated trials of one protocol, on this machine or on a Dask cluster.

A sweep file (TOML, :mod:`exo_cli.sweep.spec`) names a protocol, the parameters to vary by their
dotted key paths (grids and seeded random sampling), the subjects, the seeds and the metrics to
keep. :mod:`~exo_cli.sweep.plan` turns it into runs and batches, validated before anything
runs; :mod:`~exo_cli.sweep.execute` simulates the batches through
:func:`exo_cli.run.batch.run_batch` (the same controller, plant and loop as ``exo run-trial``) on
a local process pool or a Dask cluster, persisting each finished batch so that a killed sweep
resumes; :mod:`~exo_cli.sweep.results` writes the one Parquet table; :mod:`~exo_cli.sweep.summary`
says which parameters move the tracking error most (``exo analyze SWEEP.parquet``).

Nothing here is imported by ``exo --help``; pyarrow and dask are imported only when used.

Layer (``.importlinter``, held by tests/test_layering.py): beside io, below figures. May import:
analysis, emg, models, twin, run and everything below them; never io, figures, reproduce, study
or cli.
"""
