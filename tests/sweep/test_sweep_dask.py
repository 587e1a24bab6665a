"""A small sweep on a real ``dask.distributed.LocalCluster`` (2 worker processes) gives the
same table as the local run, and the batches really ran in those workers."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from conftest import rows_of
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.sweep.execute import BatchDone, run_sweep
from exo_cli.sweep.plan import load_plan
from exo_cli.sweep.results import META_KEY

distributed = pytest.importorskip("distributed")


def test_local_cluster_gives_the_local_table(tiny_dir: Path, small_reference: Path, tmp_path: Path) -> None:
    workers: set[str] = set()

    def note(info: BatchDone) -> None:
        workers.add(info.worker)

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        out = tmp_path / "dask.parquet"
        result = run_sweep(load_plan(tiny_dir / "small.toml"), out, scheduler=cluster.scheduler_address, on_batch=note)
        cli_out = tmp_path / "dask-cli.parquet"
        res = CliRunner().invoke(
            app,
            [
                "sweep",
                str(tiny_dir / "small.toml"),
                "--out",
                str(cli_out),
                "--scheduler",
                cluster.scheduler_address,
                "--quiet",
            ],
        )
        assert res.exit_code == 0, res.output
    assert result.batches_run == 6 and result.where.startswith("Dask scheduler")
    assert len(workers) == 2 and all(not w.endswith(f":{os.getpid()}") for w in workers)
    assert rows_of(out).equals(rows_of(small_reference))
    assert rows_of(cli_out).equals(rows_of(small_reference))
    hashes = {json.loads(pq.read_schema(p).metadata[META_KEY])["spec_hash"] for p in (out, small_reference)}
    assert len(hashes) == 1


def test_unreachable_scheduler_is_one_sentence(tiny_dir: Path, tmp_path: Path) -> None:
    import dask

    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        res = CliRunner().invoke(
            app,
            [
                "sweep",
                str(tiny_dir / "small.toml"),
                "--out",
                str(tmp_path / "x.parquet"),
                "--scheduler",
                "tcp://127.0.0.1:9",
                "--quiet",
            ],
        )
    assert res.exit_code == 1
    assert res.stderr.startswith("error: --scheduler tcp://127.0.0.1:9") and res.stderr.count("\n") == 1
