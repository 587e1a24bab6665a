"""Data in and out: import MATLAB/Simulink (MAT v5, v7.3) and CSV recordings as ``exo-trial/1``
files (:mod:`.importer`, driven by a map file, :mod:`.mapping`), and export trial files to MAT,
CSV and NWB (:mod:`.exporter`).

Layer (``.importlinter``, held by tests/test_layering.py): beside sweep, below figures. May
import: analysis, emg, models, twin, run and everything below them; never sweep, figures,
reproduce, study or cli.
"""

from __future__ import annotations

from exo_cli.errors import ExoError


class ImportInputError(ExoError):
    """A source recording that cannot be imported as the map says (exit status 2, bad input)."""

    exit_code = 2
