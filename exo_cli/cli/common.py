"""Shared command-line helpers: one-sentence errors, no tracebacks."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import ParamSpec, TypeVar

import typer

from exo_cli.errors import ExoError

P = ParamSpec("P")
R = TypeVar("R")


def fail(message: str, exit_code: int = 1) -> typer.Exit:
    """Print ``error: message`` on standard error and return the exit to raise."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(exit_code)


def user_errors(func: Callable[P, R]) -> Callable[P, R]:
    """Turn :class:`ExoError` (and a few OS errors) into one line on stderr and an exit status."""

    @functools.wraps(func)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return func(*args, **kwargs)
        except ExoError as err:
            raise fail(str(err), err.exit_code) from None
        except PermissionError as err:
            raise fail(f"{err.filename}: permission denied.", 1) from None
        except OSError as err:
            if err.errno == 28:  # ENOSPC
                raise fail(f"{err.filename or 'output'}: the disk is full.", 1) from None
            raise
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            sys.exit(130)

    return wrapper
