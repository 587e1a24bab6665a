"""``exo``: the console script. Each command lives in its own module and registers itself here."""

from __future__ import annotations

import typer

from exo_cli import __version__

app = typer.Typer(
    name="exo",
    help="Experiment and data-analysis toolkit for the spine-inspired soft back exoskeleton.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"exo-cli {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """Run stoop-lifting trials on the rig or a simulated plant, analyse them, draw the figures."""


def _register() -> None:
    from exo_cli.cli import commands

    for register in commands.REGISTRY:
        register(app)


_register()


def _register_file_hooks() -> None:
    """What every trial file of every command gets when it closes (exo_cli.run.file_hooks)."""
    from exo_cli.emg.hook import register_simulated_emg

    register_simulated_emg()


_register_file_hooks()


def _one_line_warnings() -> None:
    """A trial file read only in part (:class:`~exo_cli.trial.reader.TrialFileWarning`) is
    one line on stderr, ``warning: <what>``, not Python's file-and-source-line format."""
    import sys
    import warnings

    default = warnings.showwarning

    def show(message: Warning | str, category: type[Warning], *args: object, **kwargs: object) -> None:
        if category.__name__ == "TrialFileWarning":
            print(f"warning: {message}", file=sys.stderr)
        else:
            default(message, category, *args, **kwargs)  # type: ignore[arg-type]

    warnings.showwarning = show


def main() -> None:
    _one_line_warnings()
    app()
