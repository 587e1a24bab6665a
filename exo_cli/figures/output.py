"""Draw the registered figures into a folder: the library side of ``exo plot-figures``, also
used by ``exo reproduce`` and ``exo tune --figures``. Figures are saved through a temporary file
in the same folder, so an interrupted save never leaves a half-written figure under its name."""

from __future__ import annotations

from pathlib import Path
from typing import Any

FORMATS = ("png", "pdf", "svg")


def _umask() -> int:
    import os

    mask = os.umask(0)
    os.umask(mask)
    return mask


def save_figure(fig: Any, path: Path, fmt: str) -> None:
    """Save through a temporary file in the same folder, so that an interrupted save never
    leaves a half-written figure under the final name."""
    import os
    import tempfile

    from exo_cli.figures.style import publication_style

    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".{fmt}", dir=path.parent)
    os.close(fd)
    try:
        with publication_style():
            fig.savefig(tmp, format=fmt)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give a normal file's mode
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def plot_figures(
    files: list[Path],
    out: Path,
    *,
    formats: tuple[str, ...] = FORMATS,
    only: list[str] | None = None,
    width: str | None = None,
    force: bool = False,
    echo: Any = print,
    echo_err: Any = None,
    plant_params: Path | None = None,
) -> tuple[list[Path], list[dict[str, str]]]:
    """Draw the selected figures for ``files`` into ``out``; returns ``(written, problems)``.

    The library side of ``exo plot-figures`` (also for ``exo reproduce``). Raises ExoError for
    an unknown figure name, a trial figure asked for without trial files, or an existing output
    file without ``force``."""
    from exo_cli.analysis.report import analyze_trials, expand_paths, load_trials
    from exo_cli.errors import ExoError, OutputExistsError
    from exo_cli.figures.registry import FigureContext, all_figures
    from exo_cli.figures.trial_figs import FigureUnavailableError

    echo_err = echo_err or echo
    specs = all_figures()
    if only:
        unknown = [n for n in only if n not in specs]
        if unknown:
            raise ExoError(
                f"unknown figure {', '.join(repr(u) for u in unknown)}; the figures are: {', '.join(sorted(specs))}.",
                exit_code=2,
            )
        selected = [specs[n] for n in dict.fromkeys(only)]
    else:
        selected = list(specs.values())
    sweeps = [f for f in files if Path(f).suffix == ".parquet"]  # sweep tables (exo sweep)
    files = [f for f in files if Path(f).suffix != ".parquet"]
    paths = expand_paths(files) if files else []
    trials, problems = load_trials(paths, channels=None, truth=True) if paths else ([], [])
    for problem in problems:
        echo_err(f"error: {problem['reason']}")
    extra: dict[str, Any] = {"width": width} if width else {}
    if plant_params is not None:  # bench figures: predict from an identified plant file (exo-plant/1)
        from exo_cli.analysis.bench_predict import load_plant_params

        load_plant_params(plant_params)  # a bad file: one sentence, exit 2, before anything is drawn
        extra["plant_params"] = plant_params
    if sweeps:
        from exo_cli.sweep.results import figure_inputs

        extra.update(figure_inputs(sweeps))
        if not files and not only:  # a sweep table alone: its figures only
            selected = [s for s in selected if "sweep" in s.needs]
    todo = []
    for spec in selected:
        missing = [k for k in spec.needs if k not in extra]
        if spec.needs_trials and not trials:
            if only:
                raise ExoError(f"figure '{spec.name}' needs trial files; give some.", exit_code=2)
            echo_err(f"skipped {spec.name}: it needs trial files")
        elif missing:
            echo_err(f"skipped {spec.name}: it needs {', '.join(missing)}")
        else:
            todo.append(spec)
    targets = [out / f"{spec.name}.{fmt}" for spec in todo for fmt in formats]
    existing = [t for t in targets if t.exists()]
    if existing and not force:
        more = f" (and {len(existing) - 1} more)" if len(existing) > 1 else ""
        raise OutputExistsError(f"{existing[0]}: the figure exists{more}; use --force to overwrite.")
    out.mkdir(parents=True, exist_ok=True)
    ctx = FigureContext(trials=trials, analysis=analyze_trials(trials) if trials else None, extra=extra)
    for problem in (ctx.analysis or {}).get("problems", []):
        echo_err(f"warning: {problem['reason']} It is not drawn.")
    written: list[Path] = []
    for spec in todo:
        try:
            fig = spec.func(ctx)
        except FigureUnavailableError as err:
            echo_err(f"skipped {spec.name}: {err}")
            continue
        for fmt in formats:
            path = out / f"{spec.name}.{fmt}"
            save_figure(fig, path, fmt)
            written.append(path)
            echo(f"wrote {path}")
    return written, problems
