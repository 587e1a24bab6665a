"""The sweep table (Parquet): one row per run, its parts while the sweep runs, and reading it.

Columns: ``run``, ``point``, ``subject``, ``seed``, every swept parameter (the column is its
dotted path, or a scale parameter's name), the kept metrics (dotted names of
``design/metrics.md``), ``status`` (``complete`` or ``aborted``) and ``abort_reason``. A metric the
analysis could not give (an aborted run without a complete cycle, the SD of one cycle) is null.
The schema metadata holds ``exo_sweep`` (JSON: schema ``exo-sweep/1``, the sweep file's text,
its hash, the protocol's path and text, the software version, the parameters and metrics),
and, for tools that read one key, ``spec_toml`` and ``software_version``.

While a sweep runs, each finished batch is written at once to ``OUT.parts/batch-NNNNN.parquet``
(through a temporary file, fsynced, then renamed: a part is whole or absent) with the spec hash
in its metadata; the next run of the same sweep skips those batches, and refuses parts whose
hash differs. The parts are merged into ``OUT`` at the end and then removed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from exo_cli import __version__
from exo_cli.errors import ExoError
from exo_cli.sweep.spec import METRICS, RUN_COLUMNS, STATUS_COLUMNS

if TYPE_CHECKING:
    import pandas as pd
    import pyarrow as pa

    from exo_cli.sweep.plan import Batch, SweepPlan

SCHEMA = "exo-sweep/1"
META_KEY = b"exo_sweep"
PART_KEY = b"exo_sweep_part"


def pyarrow() -> Any:
    """Import pyarrow, or say how to install it (it is an optional dependency)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet
    except ImportError:
        raise ExoError("sweeps need pyarrow: pip install 'exo-cli[sweep]'.") from None
    return pa


def _arrow_type(pa: Any, dtype: str) -> Any:
    return {"float64": pa.float64(), "int64": pa.int64(), "bool": pa.bool_(), "string": pa.string()}[dtype]


def table_columns(plan: SweepPlan) -> dict[str, str]:
    """Every column of the sweep table with its type, in order."""
    cols = dict(RUN_COLUMNS)
    for p in plan.loaded.parameters:
        cols[p.column] = p.dtype
    for m in plan.loaded.metrics:
        cols[m] = METRICS.get(m, "float64")  # an analytic model's outcomes are numbers
    cols.update(STATUS_COLUMNS)
    return cols


def table_schema(plan: SweepPlan) -> pa.Schema:
    pa = pyarrow()
    return pa.schema([pa.field(name, _arrow_type(pa, t)) for name, t in table_columns(plan).items()])


def part_table(plan: SweepPlan, batch: Batch, rows: dict[str, list[Any]]) -> pa.Table:
    """A finished batch as a table: the worker's rows (runs, metrics, status) with the swept
    parameters' levels added from the plan."""
    pa = pyarrow()
    runs = rows["run"]
    if list(runs) != [r.run for r in batch.runs]:
        raise ExoError(
            f"batch {batch.index} came back with other runs than it was given (a worker of another version?)."
        )
    data = dict(rows)
    for p in plan.loaded.parameters:
        data[p.column] = [plan.points[pt].values[p.column] for pt in rows["point"]]
    schema = table_schema(plan)
    meta = {
        "spec_hash": plan.spec_hash,
        "batch": batch.index,
        "batches": len(plan.batches),
        "runs": len(runs),
        # which runs: a resumed sweep whose batches were cut otherwise must not take this part
        "first_run": int(runs[0]) if len(runs) else -1,
        "last_run": int(runs[-1]) if len(runs) else -1,
        "software_version": __version__,
    }
    table = pa.Table.from_pydict({f.name: data[f.name] for f in schema}, schema=schema)
    return table.replace_schema_metadata({PART_KEY: json.dumps(meta).encode()})


def sweep_metadata(plan: SweepPlan, extra: dict[str, Any] | None = None) -> dict[bytes, bytes]:
    """The metadata of the final table."""
    loaded = plan.loaded
    swept = {t.path for p in loaded.parameters for t in p.targets}
    doc = {
        "schema": SCHEMA,
        "name": loaded.name,
        "description": loaded.spec.description,
        "spec_path": str(loaded.path),
        "spec_toml": loaded.text,
        "spec_hash": plan.spec_hash,
        "software_version": __version__,
        "protocol_path": str(loaded.protocol_path),
        "protocol_toml": loaded.protocol_text,
        "protocol_name": loaded.protocol.name,
        "control_mode": "swept" if "controller.mode" in swept else loaded.protocol.body.controller.mode,
        "cycles": "swept" if "timing.cycles" in swept else loaded.protocol.body.timing.cycles,
        "subjects": list(loaded.subjects),
        "seeds": list(loaded.seeds),
        "parameters": [p.metadata() for p in loaded.parameters],
        "sampling": dataclasses.asdict(loaded.spec.sampling) if loaded.spec.sampling is not None else None,
        "model": loaded.spec.model,
        "metrics": list(loaded.metrics),
        **({"plant_files": loaded.plant_files} if loaded.plant_files else {}),
        "points": len(plan.points),
        "runs": len(plan.runs),
        "batches": len(plan.batches),
        "batch_size": plan.batch_size,
        **(extra or {}),
    }
    return {
        META_KEY: json.dumps(doc).encode(),
        b"spec_toml": loaded.text.encode(),
        b"software_version": __version__.encode(),
    }


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomic(table: pa.Table, path: Path) -> None:
    """Write ``table`` to ``path`` through a temporary file in the same folder (fsynced, then
    renamed), so that a kill at any moment leaves the old file, or the whole new one."""
    pyarrow()
    import pyarrow.parquet as pq

    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            pq.write_table(table, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give a normal file's mode
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def parts_dir(out: Path) -> Path:
    """Where the finished batches of the sweep writing ``out`` wait: ``OUT.parts``."""
    return out.with_name(out.name + ".parts")


class PartStore:
    """The finished batches of one sweep on disk, locked while a sweep runs on them.

    ``open()`` takes the lock (a second ``exo sweep`` on the same output is refused), removes
    leftovers of an interrupted write, and lists the batches already done. Parts of another
    sweep (another hash) are refused, or removed with ``force``."""

    def __init__(self, out: Path, plan: SweepPlan) -> None:
        self.dir = parts_dir(out)
        self.plan = plan
        self.done: dict[int, Path] = {}
        self._lock: Any = None

    def open(self, *, force: bool = False) -> PartStore:
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ExoError(f"{self.dir}: cannot create the folder for the finished batches ({err.strerror}).") from None
        self._take_lock()
        try:
            self.done = self._scan(force)
        except BaseException:
            self.close()
            raise
        return self

    def _take_lock(self) -> None:
        try:
            import fcntl
        except ImportError:  # not POSIX: no lock
            return
        fh = open(self.dir / ".lock", "a+")  # noqa: SIM115 (held until close())
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            raise ExoError(f"{self.dir}: another exo sweep is writing these batches; wait for it or stop it.") from None
        self._lock = fh

    def _scan(self, force: bool) -> dict[int, Path]:
        import pyarrow.parquet as pq

        for tmp in self.dir.glob(".*.tmp"):
            tmp.unlink(missing_ok=True)  # a write cut short: never renamed, so never counted
        done: dict[int, Path] = {}
        foreign: list[Path] = []
        for path in sorted(self.dir.glob("batch-*.parquet")):
            try:
                meta = json.loads(pq.read_schema(path).metadata[PART_KEY])
            except Exception:  # unreadable: redo that batch
                path.unlink(missing_ok=True)
                continue
            if meta.get("spec_hash") != self.plan.spec_hash:
                foreign.append(path)
                continue
            b = int(meta["batch"])
            if (
                0 <= b < len(self.plan.batches)
                and meta.get("runs") == len(self.plan.batches[b].runs)
                and meta.get("batches") == len(self.plan.batches)
                and (meta.get("first_run"), meta.get("last_run"))
                == (self.plan.batches[b].runs[0].run, self.plan.batches[b].runs[-1].run)
                and path == self.part_path(b)
            ):
                done[b] = path
            else:
                path.unlink(missing_ok=True)
        if foreign:
            if not force:
                raise ExoError(
                    f"{self.dir}: holds {len(foreign)} finished batches of another sweep (a different sweep file, "
                    "protocol or software version); use --force to discard them, or remove the folder."
                )
            for path in foreign:
                path.unlink(missing_ok=True)
        return done

    def part_path(self, batch: int) -> Path:
        return self.dir / f"batch-{batch:05d}.parquet"

    def write(self, batch: int, table: pa.Table) -> Path:
        path = self.part_path(batch)
        write_atomic(table, path)
        self.done[batch] = path
        return path

    def merged(self) -> pa.Table:
        """Every part, in run order; checks that every run is there exactly once."""
        pa = pyarrow()
        import pyarrow.parquet as pq

        missing = [b.index for b in self.plan.batches if b.index not in self.done]
        if missing:
            raise ExoError(f"{self.dir}: batch {missing[0]} is missing; run the sweep again to finish it.")
        tables = [pq.read_table(self.done[b.index]).replace_schema_metadata(None) for b in self.plan.batches]
        table = pa.concat_tables(tables).sort_by("run")
        runs = table.column("run").to_pylist()
        if runs != list(range(len(self.plan.runs))):
            raise ExoError(
                f"{self.dir}: the finished batches do not hold every run once; remove the folder and run again."
            )
        return table

    def close(self) -> None:
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def remove(self) -> None:
        """Delete the parts and the folder (after the final table is written)."""
        for path in self.done.values():
            path.unlink(missing_ok=True)
        self.close()
        (self.dir / ".lock").unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            self.dir.rmdir()


@dataclass
class SweepTable:
    """A sweep table read back: the rows as a DataFrame and the ``exo_sweep`` metadata."""

    path: Path
    frame: pd.DataFrame
    meta: dict[str, Any]

    @property
    def parameters(self) -> list[dict[str, Any]]:
        return list(self.meta.get("parameters", []))

    @property
    def metrics(self) -> list[str]:
        return list(self.meta.get("metrics", []))


def read_sweep(path: str | Path) -> SweepTable:
    """Read a sweep table; one sentence if ``path`` is not one (exit status 1, 2 if missing)."""
    path = Path(path)
    if not path.is_file():
        raise ExoError(f"{path}: no such sweep table.", exit_code=2)
    pyarrow()
    import pyarrow.parquet as pq

    from exo_cli.untrusted import check_parquet

    check_parquet(path, ExoError)  # rows and cells under a stated maximum, before any allocation
    try:
        table = pq.read_table(path)
    except Exception as err:
        raise ExoError(f"{path}: not a readable Parquet file ({str(err).splitlines()[0]}).") from None
    raw = (table.schema.metadata or {}).get(META_KEY)
    if raw is None:
        raise ExoError(f"{path}: not an exo sweep table (no exo_sweep metadata; write one with exo sweep).")
    try:
        meta = json.loads(raw)
    except (ValueError, RecursionError):
        raise ExoError(f"{path}: its exo_sweep metadata is not valid JSON.") from None
    if not isinstance(meta, dict):
        raise ExoError(f"{path}: its exo_sweep metadata is not a JSON object.")
    if meta.get("schema") != SCHEMA:
        raise ExoError(f"{path}: sweep table schema {meta.get('schema')!r}, this version reads {SCHEMA!r}.")
    frame = table.to_pandas()
    _check_sweep_frame(path, frame, meta)
    return SweepTable(path=path, frame=frame, meta=meta)


def _check_sweep_frame(path: Path, frame: Any, meta: dict[str, Any]) -> None:
    """The columns a summary reads are there with their types (a file is untrusted input)."""
    import numpy as np
    import pandas as pd

    from exo_cli.sweep.summary import TARGETS

    for col in ("status", "abort_reason", "subject"):
        if col not in frame.columns:
            raise ExoError(f"{path}: the sweep table has no column '{col}'.")
    params = meta.get("parameters", [])
    if not isinstance(params, list) or not all(
        isinstance(p, dict) and isinstance(p.get("column"), str) and isinstance(p.get("kind"), str) for p in params
    ):
        raise ExoError(f"{path}: its exo_sweep metadata's 'parameters' is not a list of parameters.")
    for p in params:
        if p["column"] not in frame.columns:
            raise ExoError(f"{path}: the sweep table has no column '{p['column']}' for its parameter.")
        x = frame[p["column"]]
        if pd.api.types.is_float_dtype(x) and not np.isfinite(x.to_numpy()).all():
            raise ExoError(f"{path}: parameter column '{p['column']}' holds values that are not finite.")
    from exo_cli.untrusted import MAX_ABS_SAMPLE

    for metric, _label, _unit in TARGETS:
        if metric in frame.columns and not (
            pd.api.types.is_numeric_dtype(frame[metric]) and not pd.api.types.is_bool_dtype(frame[metric])
        ):
            raise ExoError(f"{path}: column '{metric}' holds {frame[metric].dtype} values, not numbers.")
        if metric in frame.columns:  # NaN: a run that gave none; inf or beyond 1e12: not a result
            y = frame[metric].to_numpy(dtype=float, na_value=np.nan)
            if (np.abs(y[~np.isnan(y)]) > MAX_ABS_SAMPLE).any():
                raise ExoError(f"{path}: column '{metric}' holds values that are infinite or beyond 1e12.")


def figure_inputs(paths: list[Path]) -> dict[str, Any]:
    """``FigureContext.extra`` for ``exo plot-figures SWEEP.parquet``: ``{"sweep": SweepTable}``."""
    if len(paths) != 1:
        raise ExoError("give one sweep table (.parquet) at a time.", exit_code=2)
    return {"sweep": read_sweep(paths[0])}
