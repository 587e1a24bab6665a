"""User-facing errors: one sentence naming the file and the field, and an exit status.

Anything the user can get wrong (a protocol, a rig file, a trial file, a path on the command line)
raises one of these; the command-line layer prints the message alone, without a traceback, and
exits with ``exit_code``.
"""

from __future__ import annotations


class ExoError(Exception):
    """A problem the user can fix; ``str(err)`` is one sentence naming the file and the field."""

    exit_code: int = 1

    def __init__(self, message: str, *, exit_code: int | None = None) -> None:
        super().__init__(message)
        if exit_code is not None:
            self.exit_code = exit_code


class ConfigError(ExoError):
    """A protocol, rig or sweep file that cannot be used as written (exit status 2)."""

    exit_code = 2


class TrialFileError(ExoError):
    """A file that is not a readable ``exo-trial/1`` trial file."""

    exit_code = 1


class OutputExistsError(ExoError):
    """An output file exists and the user did not ask to overwrite it."""

    exit_code = 1
