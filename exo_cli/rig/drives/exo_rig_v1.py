"""The paper's own drive board (``design/rig-interface.md``) behind :class:`~exo_cli.rig.drives.base.DriveBackend`.

:class:`ExoRigV1Link` is :class:`exo_cli.rig.drive.DriveLink` unchanged (its frames, counter,
receive thread and polled drain) with the start-up checks that the rig plant made before the
drive links had a common interface: the drive answers the keep-alive's mode-0 frames, echoes
their counter, and reports neither a fault, a tripped watchdog, nor enabled.
"""

from __future__ import annotations

import time
from typing import Any

from exo_cli.errors import ExoError
from exo_cli.plant.base import FLAG_ENABLED, FLAG_FAULT, FLAG_OVERCURRENT, FLAG_OVERTEMP, FLAG_WATCHDOG
from exo_cli.rig.dbc import load_database
from exo_cli.rig.drive import DriveLink
from exo_cli.rig.drives.base import DriveBackend

FAULT_FLAGS = FLAG_FAULT | FLAG_OVERCURRENT | FLAG_OVERTEMP
PROTOCOL = "exo-rig-v1"


class ExoRigV1Link(DriveLink, DriveBackend):
    """rig-interface.md's DriveCommand / DriveStatus / DriveSensors (see the module docstring)."""

    protocol = PROTOCOL

    def __init__(self, bus: Any, rig: Any = None, **kwargs: Any) -> None:
        super().__init__(bus, **kwargs)

    def bring_up(self, timeout_s: float, where: str, source: str, max_counter_lag: int = 5) -> None:
        t_open = time.perf_counter()
        deadline = t_open + timeout_s
        while time.perf_counter() < deadline:
            st, se = self.status, self.sensors
            if st is not None and se is not None and st[0] > t_open and se[0] > t_open and self.received["status"] >= 5:
                break
            time.sleep(0.002)
        else:
            st = self.status
            if st is None or st[0] <= t_open:
                extra = f"; sending failed: {self.last_send_error}" if self.send_errors else ""
                raise ExoError(
                    f"{source}: the drive did not answer on {where} within {timeout_s:g} s "
                    f"(no DriveStatus 0x281 to DriveCommand 0x200 mode 0{extra})."
                )
            raise ExoError(
                f"{source}: the drive answers on {where} but sent no DriveSensors 0x282 "
                f"(the load cell) within {timeout_s:g} s."
            )
        # the keep-alive's frames must be echoed: a drive that applies nothing is not driven
        time.sleep(0.005)
        st = self.status
        assert st is not None
        lag = (self.counter - st[4]) & 0xFF
        if lag > max_counter_lag:
            raise ExoError(
                f"{source}: the drive does not echo the command counter (counter_echo {st[4]}, "
                f"last counter sent {self.counter}): it is not applying commands."
            )
        flags = st[3]
        if flags & FAULT_FLAGS:
            raise ExoError(
                f"{source}: the drive reports a fault at start-up (flags 0x{flags:02x}); clear "
                "it on the drive before a trial."
            )
        if flags & FLAG_WATCHDOG:
            raise ExoError(
                f"{source}: the drive's command watchdog stays tripped after mode 0 "
                f"(flags 0x{flags:02x}): it did not re-arm."
            )
        if flags & FLAG_ENABLED:
            raise ExoError(
                f"{source}: the drive reports enabled while commanded mode 0 (flags "
                f"0x{flags:02x}): it does not obey the disable command."
            )

    def identity(self) -> dict[str, Any]:
        db = load_database()
        return {"protocol": PROTOCOL, "interface": "design/rig-interface.md version 1", "dbc_sha256": db.sha256}
