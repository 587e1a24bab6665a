"""Hooks that add to a trial file when its last rows are in it, before its status is set and it
is compressed (``TrialWriter.before_close``): what a layer above the run layer computes from
the whole trial, such as the simulated subject's EMG (:mod:`exo_cli.emg.hook`), without the
session importing it (the layers of ``.importlinter``: run sits below models and emg).

A layer above registers a factory once (:func:`register`; the ``exo`` command does it for
every command); the session asks every factory, for each trial file, for a hook or None. On
the separate writer process (which reopens the files and cannot take a function), the hooks
run on the closed files after the session (:func:`run_pending`), and the file is compressed
again. A failing hook is a note on stderr, never a lost trial.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from exo_cli.protocol.schema import ProtocolBody, Subject

if TYPE_CHECKING:
    from exo_cli.trial.writer import TrialWriter

FileHook = Callable[[Any], None]  #: called with the open h5py.File
#: (protocol body, subject, seed, plant kind "sim" or "rig") -> a hook for that file, or None
HookFactory = Callable[[ProtocolBody, Subject, int, str], "FileHook | None"]

FACTORIES: list[HookFactory] = []


def register(factory: HookFactory) -> None:
    """Ask ``factory`` for a hook for every trial file from now on (once per factory)."""
    if factory not in FACTORIES:
        FACTORIES.append(factory)


def _chain(hooks: list[FileHook]) -> FileHook:
    if len(hooks) == 1:
        return hooks[0]

    def run_all(f: Any) -> None:
        for h in hooks:
            h(f)

    return run_all


def attach(
    writers: Sequence[TrialWriter],
    body: ProtocolBody,
    subjects: Sequence[Subject],
    seed: int,
    plant_kind: str,
    in_process: bool,
) -> list[tuple[int, FileHook]]:
    """Give each writer its hooks (``before_close``); with ``in_process`` return them instead,
    as (file index, hook), for :func:`run_pending` after the files are closed."""
    pending: list[tuple[int, FileHook]] = []
    for b, (w, s) in enumerate(zip(writers, subjects, strict=True)):
        hooks = [h for factory in FACTORIES if (h := factory(body, s, seed, plant_kind)) is not None]
        if not hooks:
            continue
        if in_process:
            pending.append((b, _chain(hooks)))
        else:
            w.before_close = _chain(hooks)
    return pending


def run_pending(paths: Sequence[Path], pending: Sequence[tuple[int, FileHook]]) -> list[str]:
    """The hooks of :func:`attach` on the closed files, each compressed again; the notes."""
    import h5py

    from exo_cli.trial.writer import compress_file

    notes = []
    for b, hook in pending:
        try:
            with h5py.File(paths[b], "r+") as f:
                hook(f)
        except Exception as err:
            why = str(err).splitlines()[0] if str(err) else type(err).__name__
            notes.append(f"{paths[b]}: {why}")
            print(f"note: {notes[-1]}", file=sys.stderr)
            continue
        note = compress_file(paths[b])
        if note:
            notes.append(note)
    return notes
