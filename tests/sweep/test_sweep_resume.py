"""A sweep stopped half-way (an exception after some batches, or SIGKILL) resumes without
simulating a finished batch again, and gives the table of an uninterrupted run; parts of
another sweep are refused; a table is never overwritten without --force."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import rows_of
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.errors import ExoError, OutputExistsError
from exo_cli.sweep import execute
from exo_cli.sweep import plan as plan_mod
from exo_cli.sweep.execute import BatchDone, run_sweep
from exo_cli.sweep.plan import SweepPlan, load_plan
from exo_cli.sweep.results import parts_dir


class StopSweepError(Exception):
    pass


@pytest.fixture
def counted(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """The batches this process simulates (in-process runs call execute.simulate_batch)."""
    seen: list[int] = []
    real = execute.simulate_batch

    def counting(task: execute.BatchTask) -> execute.BatchResult:
        seen.append(task.batch)
        return real(task)

    monkeypatch.setattr(execute, "simulate_batch", counting)
    return seen


def part_times(out: Path) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in sorted(parts_dir(out).glob("batch-*.parquet"))}


def test_resume_after_an_exception_redoes_no_finished_batch(
    tiny_dir: Path, small_reference: Path, tmp_path: Path, counted: list[int]
) -> None:
    plan = load_plan(tiny_dir / "small.toml")
    out = tmp_path / "small.parquet"

    def stop_after_two(info: BatchDone) -> None:
        if info.done == 2:
            raise StopSweepError

    with pytest.raises(StopSweepError):
        run_sweep(plan, out, workers=1, on_batch=stop_after_two)
    assert counted == [0, 1] and not out.exists()
    before = part_times(out)
    assert sorted(before) == ["batch-00000.parquet", "batch-00001.parquet"]
    counted.clear()
    seen_at_start: dict[str, int] = {}
    result = run_sweep(
        plan,
        out,
        workers=1,
        on_start=lambda info, where: seen_at_start.update(part_times(out)),
        on_batch=lambda info: None,
    )
    assert counted == [2, 3, 4, 5]  # only the batches not on disk
    assert result.batches_reused == 2 and result.batches_run == 4
    assert seen_at_start == before  # the finished parts were read, not rewritten
    assert rows_of(out).equals(rows_of(small_reference))
    assert not parts_dir(out).exists()  # merged, then removed


def test_a_part_of_batches_cut_otherwise_is_not_taken(
    tiny_dir: Path, small_reference: Path, tmp_path: Path, counted: list[int], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The same sweep file, its batches cut at another size (the memory bound per batch changed
    with the software): a finished part whose run count happens to equal a new batch's holds
    other runs, and is simulated again, not merged."""
    (tmp_path / "tiny.toml").write_bytes((tiny_dir / "tiny.toml").read_bytes())
    spec = tmp_path / "s.toml"  # no batch_size: batches as large as the memory bound allows
    spec.write_text((tiny_dir / "small.toml").read_text().replace("batch_size = 4\n", ""), encoding="utf-8")
    out = tmp_path / "s.parquet"
    ticks = load_plan(spec).batches[0].n_ticks

    def plan_within(runs: int) -> SweepPlan:
        with monkeypatch.context() as m:
            m.setattr(plan_mod, "MAX_BATCH_BYTES", runs * ticks * plan_mod.BYTES_PER_TICK)
            return load_plan(spec)

    plan, small = plan_within(5), plan_within(4)
    assert [len(b.runs) for b in plan.batches] == [5, 5, 5, 5, 4]
    assert [len(b.runs) for b in small.batches] == [4] * 6 and small.spec_hash == plan.spec_hash

    def stop_after_five(info: BatchDone) -> None:
        if info.done == 5:
            raise StopSweepError

    with pytest.raises(StopSweepError):
        run_sweep(small, out, workers=1, on_batch=stop_after_five)
    assert len(part_times(out)) == 5  # batch 4 of these: runs 16-19
    counted.clear()
    result = run_sweep(plan, out, workers=1)  # its batch 4: runs 20-23, also 4 runs
    assert sorted(counted) == [0, 1, 2, 3, 4] and result.batches_reused == 0
    assert rows_of(out).equals(rows_of(small_reference))


def test_resume_after_sigkill(tiny_dir: Path, tmp_path: Path, counted: list[int]) -> None:
    # 120 runs in 8 batches of 15 (was 240 in 8 of 30): the kill lands once the first part is on
    # disk, whatever a batch's length; the resumed table is then compared with an uninterrupted run
    spec = tmp_path / "kill.toml"
    (tmp_path / "tiny.toml").write_bytes((tiny_dir / "tiny.toml").read_bytes())
    spec.write_text(
        (tiny_dir / "small.toml")
        .read_text()
        .replace("seeds = [0, 5]", "replicates = 10")
        .replace("batch_size = 4", "batch_size = 15"),
        encoding="utf-8",
    )
    plan = load_plan(spec)
    assert len(plan.batches) == 8
    out = tmp_path / "kill.parquet"
    proc = subprocess.Popen(
        [sys.executable, "-m", "exo_cli", "sweep", str(spec), "--out", str(out), "--workers", "1", "--quiet"],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 60
    try:
        while not part_times(out) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    before = part_times(out)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read() if proc.stderr else ""
    assert 1 <= len(before) < 8 and not out.exists()
    done = {int(name[6:11]) for name in before}
    seen_at_start: dict[str, int] = {}
    result = run_sweep(plan, out, workers=1, on_start=lambda info, where: seen_at_start.update(part_times(out)))
    assert sorted(counted) == sorted(set(range(8)) - done)  # nothing finished is simulated again
    assert result.batches_reused == len(done)
    assert {k: v for k, v in seen_at_start.items() if k in before} == before
    reference = tmp_path / "reference.parquet"
    run_sweep(plan, reference, workers=1)
    assert rows_of(out).equals(rows_of(reference))


def test_parts_of_another_sweep_are_refused_then_discarded_with_force(
    tiny_dir: Path, tmp_path: Path, counted: list[int]
) -> None:
    (tmp_path / "tiny.toml").write_bytes((tiny_dir / "tiny.toml").read_bytes())
    spec = tmp_path / "s.toml"
    spec.write_text((tiny_dir / "small.toml").read_text(), encoding="utf-8")
    out = tmp_path / "s.parquet"

    def stop(info: BatchDone) -> None:
        raise StopSweepError

    with pytest.raises(StopSweepError):
        run_sweep(load_plan(spec), out, workers=1, on_batch=stop)
    assert len(part_times(out)) == 1
    spec.write_text(spec.read_text().replace("seeds = [0, 5]", "seeds = [0, 6]"), encoding="utf-8")
    changed = load_plan(spec)
    with pytest.raises(ExoError, match="another sweep") as err:
        run_sweep(changed, out, workers=1)
    assert "--force" in str(err.value) and len(part_times(out)) == 1
    counted.clear()
    run_sweep(changed, out, workers=1, force=True)
    assert sorted(counted) == list(range(6))  # the foreign part was not used
    assert out.exists()


def test_a_damaged_part_is_simulated_again(tiny_dir: Path, tmp_path: Path, counted: list[int]) -> None:
    (tmp_path / "tiny.toml").write_bytes((tiny_dir / "tiny.toml").read_bytes())
    spec = tmp_path / "s.toml"
    spec.write_text((tiny_dir / "small.toml").read_text(), encoding="utf-8")
    out = tmp_path / "s.parquet"
    parts = parts_dir(out)
    parts.mkdir()
    (parts / "batch-00003.parquet").write_bytes(b"PAR1 not really")
    (parts / ".batch-00004.parquet.x.tmp").write_bytes(b"half a write")
    run_sweep(load_plan(spec), out, workers=1)
    assert sorted(counted) == list(range(6)) and not parts.exists()


def test_an_existing_table_is_not_overwritten(tiny_dir: Path, small_reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "t.parquet"
    out.write_bytes(small_reference.read_bytes())
    before = out.read_bytes()
    with pytest.raises(OutputExistsError):
        run_sweep(load_plan(tiny_dir / "small.toml"), out, workers=1)
    res = CliRunner().invoke(app, ["sweep", str(tiny_dir / "small.toml"), "--out", str(out), "--quiet"])
    assert res.exit_code == 1 and "--force" in res.stderr and res.stderr.count("\n") == 1
    assert out.read_bytes() == before and not parts_dir(out).exists()
