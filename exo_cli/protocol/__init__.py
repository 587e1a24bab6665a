"""Protocol files: what a trial runs (timing, load, subjects, controller, safety limits).

Layer (``.importlinter``, held by tests/test_layering.py): below plant. May import: plant_params
(the plant's parameter schema), trial, config and the foundations (errors, units); never plant,
control, safety, rig, run or above. (One known exception, ``plant_files`` reading a twin's plant
file, is listed in ``.importlinter``.)
"""

from exo_cli.protocol.load import Protocol, load_protocol
from exo_cli.protocol.schema import Subject

__all__ = ["Protocol", "Subject", "load_protocol"]
