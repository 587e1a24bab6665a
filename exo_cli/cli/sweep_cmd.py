"""``exo sweep SPEC.toml``: many simulated trials of one protocol, one Parquet table of results.

Only typer is imported here; the sweep machinery (numpy, pyarrow, the simulation, dask) is
imported inside the command so that ``exo --help`` stays fast.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from exo_cli.cli.common import user_errors


def _progress(quiet: bool) -> Any:
    """A rich progress bar on stderr (batches done, runs, elapsed, time left), or nothing."""
    if quiet:
        return None
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(bar_width=24),
        MofNCompleteColumn(),
        TextColumn("batches, {task.fields[runs]} runs"),
        TimeElapsedColumn(),
        TextColumn("left"),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=False,
    )


def sweep(
    spec: Path = typer.Argument(..., help="Sweep file (TOML), e.g. protocols/sweep-friction.toml.", show_default=False),
    out: Path | None = typer.Option(
        None, "--out", "-o", help="Parquet table to write (default: the file's output key, else NAME.parquet)."
    ),
    scheduler: str | None = typer.Option(
        None,
        "--scheduler",
        help="Run on this Dask scheduler (tcp://HOST:8786) instead of the local cores.",
        metavar="ADDRESS",
    ),
    workers: int | None = typer.Option(
        None, "--workers", "-j", help="Local worker processes (default: every core; 1: in this process).", min=1
    ),
    force: bool = typer.Option(
        False, "--force", help="Overwrite an existing table and discard finished batches of another sweep."
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar; only the result line."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Validate the file and print the plan; run nothing."),
    plant_params: list[str] = typer.Option(
        [],
        "--plant-params",
        help="A plant file (exo-plant/1) over the protocol's [plant]: PATH for every subject, or ID=PATH for one "
        "(repeatable); swept plant values still win.",
        metavar="[ID=]PLANT.toml",
    ),
) -> None:
    """Simulate every run of the sweep file SPEC and write one Parquet table, a row per run.

    The file names a protocol, the parameters to vary by dotted key path
    (grids, seeded random draws), the subjects, the seeds and the metrics to
    keep: see protocols/sweep-friction.toml and exo_cli/sweep/spec.py. It is
    validated before anything runs. Runs are simulated in batches through the
    run-trial code; each finished batch is saved at once in OUT.parts/, so a
    sweep stopped half-way resumes where it stopped when run again.

    Never overwrites a table unless --force. Exit status 0 done, 1 a failure,
    2 a bad file or option, 130 interrupted (the finished batches are kept).
    """
    from exo_cli.errors import ExoError
    from exo_cli.sweep.plan import load_plan
    from exo_cli.sweep.results import parts_dir

    if scheduler is not None and workers is not None:
        raise ExoError("--scheduler and --workers exclude each other (the cluster has its own workers).", exit_code=2)

    plan = load_plan(spec, plant_params)
    loaded = plan.loaded
    target = out or Path(loaded.spec.output or f"{loaded.name}.parquet")
    if target.suffix != ".parquet":
        raise ExoError(f"--out must name a .parquet file, not {target}.", exit_code=2)
    if dry_run:
        typer.echo(
            f"{spec}: {len(plan.points)} points x {len(loaded.subjects)} subject(s) x {len(loaded.seeds)} seed(s) "
            f"= {len(plan.runs)} runs of {loaded.protocol.name} ({loaded.protocol.body.controller.mode}), "
            f"{plan.simulated_s:.0f} s simulated, in {len(plan.batches)} batches of up to {plan.batch_size}"
        )
        for p in loaded.parameters:
            typer.echo(f"  {p.column:34s} {p.kind:6s} {', '.join(t.path for t in p.targets)}")
        typer.echo(f"  metrics: {', '.join(loaded.metrics)}")
        typer.echo(f"would write {target} (spec hash {plan.spec_hash[:12]})")
        return
    from exo_cli.sweep.execute import BatchDone, run_sweep

    bar = _progress(quiet)
    task: list[Any] = []  # the bar's task, once started

    def on_start(info: BatchDone, where: str) -> None:
        if not quiet:
            typer.echo(f"{loaded.name}: {info.runs_total} runs in {info.total} batches on {where}", err=True)
        if info.done:
            typer.echo(
                f"resuming: {info.done} of {info.total} batches already finished in {parts_dir(target)}", err=True
            )
        if bar is not None:
            bar.start()
            task.append(
                bar.add_task(
                    loaded.name, total=info.total, completed=info.done, runs=f"{info.runs_done}/{info.runs_total}"
                )
            )

    def on_batch(info: BatchDone) -> None:
        if bar is not None:
            bar.update(task[0], completed=info.done, runs=f"{info.runs_done}/{info.runs_total}")

    try:
        result = run_sweep(
            plan, target, scheduler=scheduler, workers=workers, force=force, on_start=on_start, on_batch=on_batch
        )
    except KeyboardInterrupt:
        if task:
            bar.stop()
        typer.echo(
            f"interrupted: the finished batches are kept in {parts_dir(target)}; run the same command to resume.",
            err=True,
        )
        raise typer.Exit(130) from None
    finally:
        if task:
            bar.stop()
    rate = result.simulated_s / result.elapsed_s if result.elapsed_s > 0 else float("nan")
    reused = f", {result.batches_reused} found finished" if result.batches_reused else ""
    typer.echo(
        f"wrote {result.out}: {result.runs} runs ({result.complete} complete, {result.aborted} aborted), "
        f"{result.batches_run} batches simulated{reused} on {result.where} in {result.elapsed_s:.1f} s "
        f"({rate:.0f} simulated trial-s per s)"
    )


def register(app: typer.Typer) -> None:
    app.command("sweep")(user_errors(sweep))
