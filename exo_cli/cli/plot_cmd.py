"""``exo plot-figures [FILES...] --out DIR``: draw every registered figure whose inputs are there
(trial figures need trial files; model figures need none) into ``DIR/NAME.EXT``. Heavy imports
stay inside the command so that ``exo --help`` starts fast."""

from __future__ import annotations

from pathlib import Path

import typer

from exo_cli.cli.common import user_errors
from exo_cli.figures.output import FORMATS


def _split(values: list[str] | None) -> list[str]:
    out: list[str] = []
    for value in values or []:
        out.extend(v.strip() for v in value.split(",") if v.strip())
    return out


def register(app: typer.Typer) -> None:
    @app.command("plot-figures")
    @user_errors
    def plot_figures_cmd(
        files: list[Path] | None = typer.Argument(
            None,
            help="Trial files (.h5) or folders of them, or a sweep table (.parquet); none: model figures only.",
            show_default=False,
        ),
        out: Path = typer.Option(Path("figures"), "--out", "-o", help="Output folder."),
        fmt: str = typer.Option("png,pdf,svg", "--format", "-f", help="Comma-separated: png, pdf, svg."),
        only: list[str] | None = typer.Option(
            None,
            "--only",
            help="Only these figures (NAME[,NAME]; repeatable).",
            metavar="NAMES",
        ),
        width: str | None = typer.Option(
            None,
            "--width",
            help="Force every figure to IEEE 'single' (3.5 in) or 'double' "
            "(7.16 in) column width (default: each figure's own).",
        ),
        force: bool = typer.Option(False, "--force", help="Overwrite existing figure files."),
        plant_params: Path | None = typer.Option(
            None,
            "--plant-params",
            help="Bench figures: predict the loop from this identified plant file "
            "(exo-plant/1) instead of the simulated plant's own parameters.",
            metavar="PLANT.toml",
        ),
        list_only: bool = typer.Option(False, "--list", help="List the figures and exit."),
    ) -> None:
        """Draw the paper's figures (Fig. 11-13 and a closed- vs open-loop comparison from trial
        files; the model figures without files) as DIR/NAME.EXT.

        Never overwrites a figure file unless --force. Exit status 1 when a trial file could
        not be read (the other figures are still drawn), 2 for a usage error.
        """
        from exo_cli.errors import ExoError
        from exo_cli.figures.output import plot_figures
        from exo_cli.figures.registry import all_figures

        if list_only:
            for name, spec in sorted(all_figures().items()):
                kind = "trials" if spec.needs_trials else "models"
                typer.echo(f"{name:22s} [{kind}] {spec.description}")
            return
        formats = tuple(dict.fromkeys(f.strip().lower().lstrip(".") for f in fmt.split(",") if f.strip()))
        bad = [f for f in formats if f not in FORMATS]
        if bad or not formats:
            raise ExoError(
                f"unknown format {', '.join(repr(b) for b in bad) or repr(fmt)}; use "
                f"{', '.join(FORMATS)} (comma-separated).",
                exit_code=2,
            )
        if width is not None and width not in ("single", "double"):
            raise ExoError(f"--width must be 'single' or 'double', not '{width}'.", exit_code=2)
        _, problems = plot_figures(
            list(files or []),
            out,
            formats=formats,
            only=_split(only) or None,
            width=width,
            force=force,
            echo=typer.echo,
            echo_err=lambda m: typer.echo(m, err=True),
            plant_params=plant_params,
        )
        if problems:
            raise typer.Exit(1)
