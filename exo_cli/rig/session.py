"""``exo run-trial PROTOCOL --plant rig --rig RIG.toml``: open the rig for one subject.

:func:`open_rig_plant` validates the rig file (one sentence naming the file and the key, exit
status 2), merges its ``[limits]`` into the protocol's ``[safety]`` (the stricter of each: the
plant's :meth:`~exo_cli.rig.plant.RigPlant.safety_limits` hands them to the supervisor and the
controller), opens the bus and the IMU port, checks that the drive answers and the IMU streams,
and returns a :class:`~exo_cli.rig.plant.RigPlant` that feeds the drive mode 0 (its
keep-alive) until the control loop's first command: the loop's kernel warm-up and the file
creation in ``run_session`` happen while the drive's watchdog stays fed.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from exo_cli.protocol.load import Protocol
from exo_cli.protocol.schema import SafetyConfig, Subject, TimingConfig
from exo_cli.rig.config import load_rig_file, merged_safety
from exo_cli.rig.plant import RigPlant


def rig_safety(rig_path: str | Path, safety: SafetyConfig) -> SafetyConfig:
    """The limits the supervisor enforces on this rig: ``safety`` made stricter by the rig
    file's ``[limits]`` (never looser)."""
    rig = load_rig_file(rig_path)
    return merged_safety(safety, rig.config.limits, source=str(rig.path))


def open_rig_plant(
    rig_path: Path,
    protocol: Protocol,
    subject: Subject,
    *,
    cycles: int | None = None,
    bus: Any = None,
    serial_port: Any = None,
    reset_drive_fault: bool = False,
) -> RigPlant:
    """Validate ``rig_path``, open the rig and check it; the returned plant is feeding the
    drive mode 0. ``cycles`` is the ``--cycles`` override; ``bus`` and ``serial_port`` replace
    the ones the rig file names (tests, tools). The subject's cues are the run layer's
    (``SessionOptions.cue``, :class:`exo_cli.run.cues.CueSpeaker`)."""
    rig = load_rig_file(rig_path)
    timing: TimingConfig = protocol.body.timing
    if cycles is not None:
        timing = replace(timing, cycles=cycles)
    notes: list[str] = []
    specs = record_specs(rig, protocol, notes)  # before the rig opens: a missing stream refuses here
    plant = RigPlant(
        rig, protocol.body.safety, timing, bus=bus, serial_port=serial_port, reset_drive_fault=reset_drive_fault
    )
    plant.open()
    plant.subject_id = subject.id
    # the writer process records them (run_session hands them over; exo_cli.stream.record)
    setattr(plant, RECORD_SPECS, tuple(specs))  # a plant attribute the session reads
    setattr(plant, RECORD_NOTES, notes)
    return plant


#: the plant attributes run_session reads: the streams to record and what resolving them said
RECORD_SPECS, RECORD_NOTES = "record_specs", "record_notes"


def record_specs(rig: Any, protocol: Protocol, notes: list[str]) -> list[Any]:
    """The rig file's ``[[streams]]`` found on the network, checked against the protocol's EMG
    montage (:func:`exo_cli.stream.record.resolve_streams`); [] without any. Raises in one
    sentence for a required stream that is absent: the drive is never enabled."""
    entries = rig.config.streams
    if not entries:
        return []
    from exo_cli.stream.record import resolve_streams

    emg = getattr(protocol.body, "emg", None)
    montage = tuple(getattr(emg, "channels", ()) or ())
    return resolve_streams(entries, montage, source=str(rig.path), notes=notes)
