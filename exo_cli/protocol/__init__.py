"""Protocol files: what a trial runs (timing, load, subjects, controller, safety limits)."""

from exo_cli.protocol.schema import Protocol, Subject, load_protocol

__all__ = ["Protocol", "Subject", "load_protocol"]
