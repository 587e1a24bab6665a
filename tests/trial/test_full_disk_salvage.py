"""What the writer keeps so that a full disk loses no sample of the last good flush: the rows of
each dataset's last, partly filled chunk in memory (FlushedTail, rewritten by the salvage), and
the room of each drain set aside inside the file before HDF5 writes (FileRoom). The whole
scenario, on a real full disk, is tests/run/test_full_disk.py."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import h5py
import numpy as np
import pytest
from trial_attrs import root_attrs

from exo_cli.trial.reader import load_trial
from exo_cli.trial.schema import SIGNALS, STATUS_ABORTED, TRUTH
from exo_cli.trial.writer import CHUNK_ROWS, DiskFullError, FileRoom, TrialWriter, _libc_fallocate


def _blocks(start: int, n: int) -> dict[str, dict[str, np.ndarray]]:
    rng = np.random.default_rng(start)
    out: dict[str, dict[str, np.ndarray]] = {}
    for g, channels in (("signals", SIGNALS), ("truth", TRUTH)):
        out[g] = {
            ch.name: (np.arange(start, start + n) % 100).astype(ch.dtype)
            if np.issubdtype(ch.dtype, np.integer)
            else rng.normal(0, 10, n)
            for ch in channels
        }
    out["signals"]["time"] = np.arange(start, start + n) / 1000.0
    return out


Blocks = dict[str, dict[str, np.ndarray]]


def _written(path: Path, sizes: list[int], flush_after: set[int]) -> tuple[TrialWriter, list[Blocks]]:
    w = TrialWriter(path, root_attrs(), truth=True, timing=False)
    stored: list[Blocks] = []
    row = 0
    for i, n in enumerate(sizes):
        stored.append(w.append(_blocks(row, n)))
        row += n
        if i in flush_after:
            w.flush()
    return w, stored


def _cat(stored: list[dict[str, dict[str, np.ndarray]]], g: str, k: str) -> np.ndarray:
    return np.concatenate([b[g][k] for b in stored])


def test_the_writer_keeps_the_rows_of_the_last_flushed_chunk(tmp_path: Path) -> None:
    w, stored = _written(tmp_path / "t.h5", [700, 900, 1000, 300], flush_after={0, 2})
    w.add_events([(2.7, 2700, "fault", "after the last flush")])
    flushed = 700 + 900 + 1000
    assert w.flushed_rows == flushed
    for g, k in (("signals", "force"), ("signals", "cycle"), ("truth", TRUTH[0].name)):
        key = f"{g}/{k}"
        start = (flushed // CHUNK_ROWS) * CHUNK_ROWS
        assert w.tails.flushed[key] == flushed and w.tails.start_row(key) == start
        np.testing.assert_array_equal(w.tails.tail[key], _cat(stored, g, k)[start:flushed])
    assert [e[2] for e in w.unflushed_events()] == ["fault"]
    w.flush()
    assert w.unflushed_events() == [] and w.tails.flushed["signals/force"] == flushed + 300
    np.testing.assert_array_equal(w.tails.tail["signals/force"], _cat(stored, "signals", "force")[2048:])
    w.close("complete")


@pytest.mark.parametrize("damage", ["chunk dropped", "chunk zeroed"])
def test_repair_rewrites_the_samples_of_the_last_flush_that_the_file_lost(tmp_path: Path, damage: str) -> None:
    """What the full-disk runs showed before: the reopened file lacked the chunk that the last good
    flush had partly filled (or it read back zeros); repair() put it back from memory."""
    flushed = 2 * CHUNK_ROWS + 552
    results = {}
    for with_tails in (True, False):
        path = tmp_path / f"{with_tails}.h5"
        w, stored = _written(path, [1500, flushed - 1500, 800], flush_after={1})
        tails = w.tails.copy()
        w.abandon()  # as a failed flush leaves it: running, rows past the last flush
        with h5py.File(path, "r+") as f:
            for g in ("signals", "truth"):
                for ds in f[g].values():
                    if damage == "chunk dropped":
                        ds.resize((2 * CHUNK_ROWS,))
                    else:
                        ds[2 * CHUNK_ROWS : flushed] = 0
        event = (2.6, 2600, "write-failure", "the trial file could not be written (the disk is full)")
        kept = TrialWriter.repair(path, [event], "the disk is full", flushed, tails if with_tails else None)
        t = load_trial(path)
        results[with_tails] = (kept, t.n_samples, t.attrs["abort_reason"])
        assert t.status == STATUS_ABORTED and t.events[-1].kind == "write-failure"
        if with_tails:
            for g, block in (("signals", t.signals), ("truth", t.truth)):
                assert block is not None
                for k, values in block.items():
                    np.testing.assert_array_equal(values, _cat(stored, g, k)[:flushed], err_msg=f"{g}/{k}")
    assert results[True] == (flushed, flushed, "the disk is full")
    # without the rows in memory it can only keep the complete chunks, and says so
    assert results[False][:2] == (2 * CHUNK_ROWS, 2 * CHUNK_ROWS) and "552 samples of it lost" in results[False][2]


needs_fallocate = pytest.mark.skipif(_libc_fallocate() is None, reason="fallocate(2) is Linux's")


@needs_fallocate
def test_the_room_of_a_drain_is_set_aside_inside_the_file_and_given_back(tmp_path: Path) -> None:
    path = tmp_path / "f"
    path.write_bytes(b"x" * 5000)
    room = FileRoom(path)
    before = os.stat(path).st_blocks
    room.ensure(4 << 20)
    st = os.stat(path)
    if st.st_blocks == before:
        pytest.skip("this file system does not reserve with fallocate")
    assert st.st_size == 5000 and st.st_blocks * 512 >= 4 << 20  # reserved, the size unchanged
    room.release()
    assert os.stat(path).st_blocks <= before + 8 and path.read_bytes() == b"x" * 5000


@needs_fallocate
def test_a_full_disk_fails_the_reservation_before_anything_is_written(tmp_path: Path) -> None:
    disk = tmp_path / "disk"
    disk.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root and mount(8)")
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(disk)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        w, stored = _written(disk / "t.h5", [1500], flush_after={0})
        with open(disk / "filler", "wb") as fill:  # another program takes the disk
            fill.write(bytes(max(0, shutil.disk_usage(disk).free - 64 * 1024)))
        size = os.stat(w.path).st_size
        with pytest.raises(DiskFullError):
            w.append(_blocks(1500, 3000))
        assert w.rows == w.flushed_rows == 1500 and os.stat(w.path).st_size == size  # nothing written
        (disk / "filler").unlink()
        w.salvage([], "the disk is full")
        t = load_trial(w.path)
        assert t.status == STATUS_ABORTED and t.n_samples == 1500
        np.testing.assert_array_equal(t.signals["force"], stored[0]["signals"]["force"])
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)
