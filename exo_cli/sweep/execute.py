"""Running a sweep's batches: in this process, on a local process pool, or on a Dask cluster.

Each batch is one call of :func:`simulate_batch`: it rebuilds (and so re-validates) the
protocols of its points from the protocol's table, simulates every run as one batch through
:func:`exo_cli.run.batch.run_batch` (the controller, plant, supervisor and loop of ``exo
run-trial``), and computes the kept metrics with ``exo analyze``'s own
:func:`~exo_cli.analysis.analyze_trials`, one trial at a time. It returns only the rows (a few
hundred bytes per run), never the samples. The caller writes each finished batch to disk at
once (:class:`~exo_cli.sweep.results.PartStore`), so a killed sweep resumes where it stopped.

Where the batches run:

- default: a :class:`concurrent.futures.ProcessPoolExecutor` over the local cores (spawned
  interpreters; the numba kernels load from their on-disk cache, so a worker is ready in about
  a second). A process pool rather than a Dask ``LocalCluster``: it is in the standard library
  (a sweep needs no Dask on a laptop), starts in a fraction of a LocalCluster's time, and has
  no scheduler, nanny or dashboard to run for work that is one function call per batch;
- one batch or ``workers=1``: in this process (no start-up cost at all);
- ``scheduler=ADDRESS``: an existing ``dask.distributed`` cluster through a
  :class:`distributed.Client` (the workers need this same version of exo-cli installed; each
  result says which version computed it, and a mismatch stops the sweep).
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from exo_cli import __version__
from exo_cli.errors import ExoError, OutputExistsError
from exo_cli.sweep.plan import SweepPlan
from exo_cli.sweep.results import PartStore, part_table, pyarrow, sweep_metadata, write_atomic
from exo_cli.sweep.spec import metric_value


@dataclass(frozen=True)
class BatchTask:
    """Everything a worker needs for one batch (picklable, a few kB; no file access)."""

    spec_hash: str
    batch: int
    protocol_path: str
    protocol_data: dict[str, Any]
    protocol_text: str
    base_overrides: dict[str, Any]
    #: point index -> its overrides, for the points of this batch
    points: dict[int, dict[str, Any]]
    #: (run, point, subject id, seed)
    runs: tuple[tuple[int, int, str, int], ...]
    metrics: tuple[str, ...]
    #: an analytic model (``module:function``) in place of the simulated trial, and the points'
    #: levels by column (its inputs)
    model: str | None = None
    values: dict[int, dict[str, Any]] = field(default_factory=dict)


@dataclass
class BatchResult:
    batch: int
    rows: dict[str, list[Any]]
    elapsed_s: float
    software_version: str
    worker: str


def make_task(plan: SweepPlan, batch_index: int) -> BatchTask:
    loaded = plan.loaded
    batch = plan.batches[batch_index]
    points = {r.point: plan.points[r.point].overrides for r in batch.runs}
    return BatchTask(
        spec_hash=plan.spec_hash,
        batch=batch.index,
        protocol_path=str(loaded.protocol_path),
        protocol_data=loaded.protocol_data,
        protocol_text=loaded.protocol_text,
        base_overrides=dict(loaded.base_overrides),
        points=points,
        runs=tuple((r.run, r.point, r.subject, r.seed) for r in batch.runs),
        metrics=loaded.metrics,
        model=loaded.spec.model,
        values={pt: plan.points[pt].values for pt in points} if loaded.spec.model else {},
    )


def simulate_batch(task: BatchTask) -> BatchResult:
    """Simulate one batch and return its rows: run, point, subject, seed, the metrics, status."""
    if task.model is not None:
        return model_batch(task)
    from exo_cli.analysis import analyze_trials
    from exo_cli.protocol.load import protocol_from_table
    from exo_cli.run.batch import Variant, run_batch

    t0 = time.perf_counter()
    path = Path(task.protocol_path)
    protocols = {
        pt: protocol_from_table(task.protocol_data, task.protocol_text, path, {**task.base_overrides, **ov})
        for pt, ov in task.points.items()
    }
    variants = [
        Variant(protocols[pt], protocols[pt].subject(sid), seed, label=f"run-{run}") for run, pt, sid, seed in task.runs
    ]
    trials = run_batch(variants, reuse_buffer=True)  # a worker runs batch after batch
    names = ("run", "point", "subject", "seed", *task.metrics, "status", "abort_reason")
    rows: dict[str, list[Any]] = {k: [] for k in names}
    for (run, pt, sid, seed), trial in zip(task.runs, trials, strict=True):
        # one trial per call, numpy engine: the numbers of `exo analyze FILE` on its file
        doc = analyze_trials([trial], engine="numpy")
        block = doc["files"][0] if doc["files"] else {}
        rows["run"].append(run)
        rows["point"].append(pt)
        rows["subject"].append(sid)
        rows["seed"].append(seed)
        for m in task.metrics:
            rows[m].append(metric_value(block, m))
        rows["status"].append(trial.status)
        rows["abort_reason"].append(str(trial.attrs.get("abort_reason", "")))
    del trials
    return BatchResult(
        batch=task.batch,
        rows=rows,
        elapsed_s=time.perf_counter() - t0,
        software_version=__version__,
        worker=f"{socket.gethostname()}:{os.getpid()}",
    )


def load_model(spec: str) -> Callable[..., dict[str, float]]:
    """The analytic model ``module:function`` of a sweep file (it is imported: a sweep file that
    names one runs its code, like a plugin)."""
    import importlib

    module, _, name = spec.partition(":")
    try:
        fn = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as err:
        raise ExoError(f"model {spec}: cannot import it ({err}).", exit_code=2) from None
    if not callable(fn):
        raise ExoError(f"model {spec} is not a function.", exit_code=2)
    return fn  # type: ignore[no-any-return]


def model_batch(task: BatchTask) -> BatchResult:
    """A batch of an analytic model: ``fn(subject=..., seed=..., **inputs)`` returns the metrics by
    name for each run (a missing or non-finite value is null, the run ``aborted``)."""
    import math

    t0 = time.perf_counter()
    fn = load_model(str(task.model))
    names = ("run", "point", "subject", "seed", *task.metrics, "status", "abort_reason")
    rows: dict[str, list[Any]] = {k: [] for k in names}
    for run, pt, sid, seed in task.runs:
        out = fn(subject=sid, seed=seed, **task.values[pt])
        rows["run"].append(run)
        rows["point"].append(pt)
        rows["subject"].append(sid)
        rows["seed"].append(seed)
        bad = []
        for m in task.metrics:
            v = out.get(m)
            ok = isinstance(v, (int, float)) and math.isfinite(float(v))
            rows[m].append(float(v) if ok else None)  # type: ignore[arg-type]
            if not ok:
                bad.append(m)
        rows["status"].append("aborted" if bad else "complete")
        rows["abort_reason"].append(f"the model gave no finite {bad[0]}" if bad else "")
    return BatchResult(
        batch=task.batch,
        rows=rows,
        elapsed_s=time.perf_counter() - t0,
        software_version=__version__,
        worker=f"{socket.gethostname()}:{os.getpid()}",
    )


def local_cores() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _in_process(tasks: Sequence[BatchTask]) -> Generator[BatchResult, None, None]:
    for task in tasks:
        yield simulate_batch(task)


def _process_pool(tasks: Sequence[BatchTask], workers: int) -> Generator[BatchResult, None, None]:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # spawn, not fork: the parent runs a progress thread, and a forked child can inherit a
    # lock held by it; a spawned worker is a clean interpreter, as a Dask worker is
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
    finished = False
    try:
        futures = [pool.submit(simulate_batch, t) for t in tasks]
        for fut in as_completed(futures):
            yield fut.result()
        finished = True
    finally:
        if not finished:  # an error or an interrupt: do not wait for the running batches
            for proc in list(getattr(pool, "_processes", {}).values()):
                proc.terminate()
        pool.shutdown(wait=finished, cancel_futures=True)


def _dask(tasks: Sequence[BatchTask], address: str) -> Generator[BatchResult, None, None]:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ExoError("--scheduler needs dask.distributed: pip install 'exo-cli[sweep]'.") from None
    try:
        # the connect timeout is dask's own setting (distributed.comm.timeouts.connect, 30 s)
        client = Client(address, set_as_default=False)  # type: ignore[no-untyped-call]
    except (OSError, TimeoutError, ValueError) as err:
        raise ExoError(f"--scheduler {address}: cannot reach a Dask scheduler there ({err}).") from None
    futures: list[Any] = []
    try:
        for t in tasks:
            key = f"exo-sweep-{t.spec_hash[:16]}-batch-{t.batch:05d}"
            futures.append(client.submit(simulate_batch, t, key=key, pure=False))
        with client.as_current():  # as_completed looks for the current client
            for fut in as_completed(futures):  # type: ignore[no-untyped-call]
                yield fut.result()
    finally:
        if futures:
            client.cancel(futures)  # type: ignore[no-untyped-call]
        client.close()  # type: ignore[no-untyped-call]


@dataclass
class BatchDone:
    """What the progress display is told after each finished batch."""

    batch: int
    done: int
    total: int
    runs_done: int
    runs_total: int
    elapsed_s: float
    worker: str


@dataclass
class SweepOutcome:
    out: Path
    runs: int
    complete: int
    aborted: int
    batches: int
    #: batches simulated by this call, and those found finished on disk
    batches_run: int
    batches_reused: int
    elapsed_s: float
    #: simulated trial time of the batches this call ran (s)
    simulated_s: float
    where: str
    statuses: dict[str, int] = field(default_factory=dict)


def run_sweep(
    plan: SweepPlan,
    out: str | Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    force: bool = False,
    on_start: Callable[[BatchDone, str], None] | None = None,
    on_batch: Callable[[BatchDone], None] | None = None,
) -> SweepOutcome:
    """Run every batch of ``plan`` not already finished on disk and write the table ``out``.

    ``scheduler``: a Dask scheduler address; else ``workers`` local processes (default: every
    core; 1: in this process). ``force``: overwrite an existing ``out`` and discard finished
    batches of another sweep. ``on_start(info, where)`` (``info.done``: batches found finished)
    and ``on_batch(info)`` report progress. Raises :class:`~exo_cli.errors.OutputExistsError`
    if ``out`` exists, ExoError for a failed batch (the finished ones stay on disk for the next
    run)."""
    pyarrow()  # before any work: the parts are Parquet
    out = Path(out)
    if scheduler is not None and workers is not None:
        raise ExoError("--scheduler and --workers exclude each other (the cluster has its own workers).", exit_code=2)
    if workers is not None and workers < 1:
        raise ExoError(f"--workers must be at least 1, not {workers}.", exit_code=2)
    if out.is_dir():
        raise ExoError(f"{out}: is a folder; give the Parquet file to write.", exit_code=2)
    if out.exists() and not force:
        raise OutputExistsError(f"{out}: the file exists; use --force to overwrite it.")
    t0 = time.perf_counter()
    store = PartStore(out, plan).open(force=force)
    try:
        todo = [b.index for b in plan.batches if b.index not in store.done]
        reused = len(plan.batches) - len(todo)
        n_workers = min(workers or local_cores(), len(todo))
        if scheduler is not None:
            where = f"Dask scheduler {scheduler}"
            runner = _dask([make_task(plan, b) for b in todo], scheduler)
        elif n_workers <= 1:
            where = "this process"
            runner = _in_process([make_task(plan, b) for b in todo])
        else:
            where = f"{n_workers} local processes"
            runner = _process_pool([make_task(plan, b) for b in todo], n_workers)
        runs_done = sum(len(plan.batches[b].runs) for b in store.done)
        if on_start is not None:
            on_start(BatchDone(-1, reused, len(plan.batches), runs_done, len(plan.runs), 0.0, ""), where)
        n_run = 0
        try:
            while True:
                try:
                    result = next(runner)
                except StopIteration:
                    break
                except ExoError:
                    raise
                except Exception as err:
                    first = (str(err).strip().splitlines() or [""])[0]
                    raise ExoError(
                        f"a batch failed ({type(err).__name__}: {first}); the {len(store.done)} finished batches "
                        f"are kept in {store.dir}: run the same command to resume."
                    ) from err
                if result.software_version != __version__:
                    raise ExoError(
                        f"worker {result.worker} runs exo-cli {result.software_version}, this is {__version__}; "
                        "install the same version on every worker."
                    )
                batch = plan.batches[result.batch]
                store.write(batch.index, part_table(plan, batch, result.rows))
                n_run += 1
                runs_done += len(batch.runs)
                if on_batch is not None:
                    on_batch(
                        BatchDone(
                            batch.index,
                            len(store.done),
                            len(plan.batches),
                            runs_done,
                            len(plan.runs),
                            result.elapsed_s,
                            result.worker,
                        )
                    )
        finally:
            runner.close()
        table = store.merged()
        statuses = table.column("status").to_pylist()
        from exo_cli.run.session import now_utc

        meta = sweep_metadata(plan, {"created_utc": now_utc()})
        if out.exists() and not force:
            raise OutputExistsError(f"{out}: the file appeared while the sweep ran; use --force to overwrite it.")
        write_atomic(table.replace_schema_metadata(meta), out)
        store.remove()
    finally:
        store.close()
    counts: dict[str, int] = {}
    for s in statuses:
        counts[s] = counts.get(s, 0) + 1
    return SweepOutcome(
        out=out,
        runs=len(plan.runs),
        complete=counts.get("complete", 0),
        aborted=len(statuses) - counts.get("complete", 0),
        batches=len(plan.batches),
        batches_run=n_run,
        batches_reused=reused,
        elapsed_s=time.perf_counter() - t0,
        simulated_s=sum(plan.batches[b].simulated_s for b in todo),
        where=where,
        statuses=counts,
    )
