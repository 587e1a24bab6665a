"""The rig's CAN layout, loaded from the DBC file shipped in the package (``exo_rig.dbc``).

``design/rig-interface.md`` fixes the frames; the DBC file states them for cantools, so that a
lab with another drive edits a DBC file, not Python. Frame identifiers and signal names are
read from the file, never repeated as numbers elsewhere. cantools is imported here only (this
module is imported only when the rig is used: ``exo --help`` stays fast).
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

DBC_NAME = "exo_rig.dbc"

#: message names in the DBC file (rig-interface.md: 0x200, 0x281, 0x282)
DRIVE_COMMAND = "DriveCommand"
DRIVE_STATUS = "DriveStatus"
DRIVE_SENSORS = "DriveSensors"


@dataclass(frozen=True)
class RigDatabase:
    """The three frames of rig-interface.md as cantools messages, and where they came from."""

    db: Any
    command: Any  #: 0x200 DriveCommand, host -> drive, once per tick
    status: Any  #: 0x281 DriveStatus, drive -> host, once per received command
    sensors: Any  #: 0x282 DriveSensors, drive -> host, right after DriveStatus
    path: str
    sha256: str


def dbc_path() -> Path:
    """The DBC file inside the installed package."""
    return Path(str(resources.files("exo_cli.rig").joinpath(DBC_NAME)))


@functools.cache
def load_database(path: str | None = None) -> RigDatabase:
    """Load (once per process) the DBC file, the packaged one unless ``path`` is given."""
    import cantools

    p = Path(path) if path else dbc_path()
    db: Any = cantools.database.load_file(str(p), database_format="dbc", strict=True)
    digest = hashlib.sha256(p.read_bytes()).hexdigest()
    return RigDatabase(
        db=db,
        command=db.get_message_by_name(DRIVE_COMMAND),
        status=db.get_message_by_name(DRIVE_STATUS),
        sensors=db.get_message_by_name(DRIVE_SENSORS),
        path=str(p),
        sha256=digest,
    )
