"""The simulated subject's EMG as a trial-file hook (:mod:`exo_cli.run.file_hooks`): every
simulated trial whose protocol has an ``[emg]`` montage gets ``/streams/emg`` and
``/truth/emg_activation`` (:mod:`exo_cli.emg.sim_stream`). Light to import: the ``exo`` command
registers it at start (:func:`register_simulated_emg`)."""

from __future__ import annotations

from typing import Any

from exo_cli.protocol.schema import ProtocolBody, Subject
from exo_cli.run import file_hooks


def simulated_emg_hook(body: ProtocolBody, subject: Subject, seed: int, plant_kind: str) -> Any:
    """The hook for one trial file, or None (the rig records real EMG; no montage, no EMG)."""
    if plant_kind != "sim" or not body.emg.channels:
        return None
    from exo_cli.emg.sim_stream import SimEmgHook

    return SimEmgHook(body, subject, seed)


def register_simulated_emg() -> None:
    file_hooks.register(simulated_emg_hook)
