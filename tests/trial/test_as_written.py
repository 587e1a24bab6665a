"""Trial files compressed as they are written (exo_cli.trial.chunks, Storage.as_written): the
chunks are HDF5's own shuffle + deflate (HDF5 reads them, and ours read HDF5's), a running file
holds whole chunks only, and the closed file equals the one the copy at close writes."""

from __future__ import annotations

import shutil
import subprocess
import zlib
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from trial_attrs import root_attrs

from exo_cli.trial.chunks import ChunkAppender, compress_chunk, shuffle, unshuffle
from exo_cli.trial.reader import load_trial
from exo_cli.trial.schema import STATUS_RUNNING, TRUTH
from exo_cli.trial.writer import AS_WRITTEN, CHUNK_ROWS, STORAGE, TrialWriter, write_trial_file

DTYPES = [np.float64, np.float32, np.int32, np.int8]


def _values(dtype: Any, shape: tuple[int, ...], seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.normal(0, 100, shape)
    if np.dtype(dtype).kind == "f":
        x.flat[3] = np.nan
        return x.astype(dtype)
    return np.clip(x, np.iinfo(dtype).min, np.iinfo(dtype).max).astype(dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_a_chunk_is_what_hdf5s_own_filters_store(dtype: Any, tmp_path: Path) -> None:
    """HDF5 compresses a chunk with its filters; our unshuffle + inflate reads it back, and HDF5
    reads ours: the same two filters, in the same order."""
    chunk = _values(dtype, (CHUNK_ROWS,), 1)
    with h5py.File(tmp_path / "f.h5", "w") as f:
        theirs = f.create_dataset("h", data=chunk, chunks=(CHUNK_ROWS,), shuffle=True, compression="gzip")
        mask, raw = theirs.id.read_direct_chunk((0,))
        assert mask == 0
        assert unshuffle(zlib.decompress(raw), chunk.dtype, chunk.shape).tobytes() == chunk.tobytes()
        ours = f.create_dataset(
            "o", shape=(CHUNK_ROWS,), dtype=dtype, chunks=(CHUNK_ROWS,), shuffle=True, compression="gzip"
        )
        ours.id.write_direct_chunk((0,), compress_chunk(chunk, 4))
        assert ours[()].tobytes() == chunk.tobytes()
    if np.dtype(dtype).itemsize > 1:  # a real transpose: byte 0 of every element first
        assert shuffle(chunk)[:CHUNK_ROWS] == chunk.view(np.uint8)[:: np.dtype(dtype).itemsize].tobytes()


def test_an_appender_writes_whole_chunks_and_the_rest_when_it_finishes(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    with h5py.File(tmp_path / "a.h5", "w") as f:
        one = f.create_dataset(
            "one", shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(CHUNK_ROWS,), **STORAGE.filters()
        )
        two = f.create_dataset(
            "two", shape=(0, 3), maxshape=(None, 3), dtype=np.float32, chunks=(256, 3), **STORAGE.filters()
        )
        apps = [ChunkAppender(one, 4), ChunkAppender(two, 4)]
        sent: list[list[np.ndarray]] = [[], []]
        for _ in range(9):
            n = int(rng.integers(1, 2500))
            for i, app in enumerate(apps):
                v = _values(app.dtype, (n,) if i == 0 else (n, 3), int(rng.integers(1 << 30)))
                sent[i].append(v)
                app.append(v)
                assert app.ds.shape[0] == app.file_rows and app.file_rows % app.chunk == 0
                assert app.rows == sum(len(x) for x in sent[i])
        for app in apps:
            app.finish()
        for app, parts in zip(apps, sent, strict=True):
            assert app.ds[()].tobytes() == np.concatenate(parts).tobytes()
        with pytest.raises(ValueError, match="not a chunked shuffle"):
            ChunkAppender(f.create_dataset("plain", shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(8,)), 4)


def _blocks(n: int) -> dict[str, dict[str, np.ndarray]]:
    rng = np.random.default_rng(3)
    sig = {
        "time": np.arange(n) / 1000.0,
        "force": rng.uniform(0, 200, n),
        "force_ref": rng.uniform(0, 200, n),
        "force_ref_law": rng.uniform(0, 200, n),
        "trunk_angle": rng.normal(0, 0.5, n),
        "trunk_velocity": rng.normal(0, 1, n),
        "trunk_acceleration": rng.normal(0, 5, n),
        "motor_current": rng.normal(0, 2, n),
        "motor_velocity": rng.normal(0, 50, n),
        "velocity_ref": rng.normal(0, 50, n),
        "current_ref": np.zeros(n),
        "motor_position": np.cumsum(rng.normal(0, 0.01, n)),
        "cycle": (np.arange(n) // 3000).astype(np.int32),
        "phase": (np.arange(n) // 1500 % 2).astype(np.int8),
        "drive_mode": np.ones(n, dtype=np.int8),
    }
    sig["force"][5] = np.nan
    return {"signals": sig, "truth": {ch.name: rng.normal(0, 1, n) for ch in TRUTH}}


def _write(path: Path, storage: Any, blocks: dict[str, dict[str, np.ndarray]], cuts: list[int]) -> list[int]:
    """Write ``blocks`` in pieces ending at ``cuts``, flushing after each; the rows on file then."""
    w = TrialWriter(path, root_attrs(), truth=True, timing=False, storage=storage)
    on_file = []
    start = 0
    for stop in cuts:
        w.append({g: {k: v[start:stop] for k, v in b.items()} for g, b in blocks.items()})
        w.add_events([(stop / 1000.0, stop, "note", f"row {stop}")])
        w.flush()
        with h5py.File(path, "r") as f:
            assert f.attrs["status"] == STATUS_RUNNING
            on_file.append(int(f["signals/force"].shape[0]))
        start = stop
    w.close("complete")
    return on_file


def test_a_file_compressed_as_written_equals_the_one_compressed_when_it_closes(tmp_path: Path) -> None:
    n = 4 * CHUNK_ROWS + 333
    blocks = _blocks(n)
    cuts = [700, 2100, 2100 + CHUNK_ROWS, n]
    on_file = _write(tmp_path / "w.h5", AS_WRITTEN, blocks, cuts)
    assert on_file == [0, 2 * CHUNK_ROWS, 3 * CHUNK_ROWS, 4 * CHUNK_ROWS]  # whole chunks only until it closes
    _write(tmp_path / "c.h5", STORAGE, blocks, cuts)
    a, b = load_trial(tmp_path / "w.h5"), load_trial(tmp_path / "c.h5")
    assert a.status == b.status == "complete" and a.n_samples == b.n_samples == n
    for g in ("signals", "truth"):
        for k, v in getattr(b, g).items():
            assert getattr(a, g)[k].tobytes() == v.tobytes(), f"/{g}/{k}"
    assert [e.message for e in a.events] == [e.message for e in b.events]
    with h5py.File(tmp_path / "w.h5", "r") as f, h5py.File(tmp_path / "c.h5", "r") as h:
        for g in ("signals", "truth"):
            for k in f[g]:
                x, y = f[g][k], h[g][k]
                assert (x.chunks, x.compression, x.compression_opts, x.shuffle) == (
                    y.chunks,
                    y.compression,
                    y.compression_opts,
                    y.shuffle,
                ), k
                assert dict(x.attrs) == dict(y.attrs), k  # the filters attribute too
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.h5", "w.h5"]


@pytest.mark.skipif(shutil.which("h5dump") is None, reason="h5dump (hdf5-tools) is not installed")
def test_h5dump_reads_a_file_compressed_as_written(tmp_path: Path) -> None:
    blocks = _blocks(CHUNK_ROWS + 10)
    path = write_trial_file(tmp_path / "d.h5", root_attrs(), blocks["signals"], truth=blocks["truth"])
    out = subprocess.run(
        ["h5dump", "-d", "/signals/cycle", "-s", str(CHUNK_ROWS + 5), "-c", "5", str(path)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "(1029): 0, 0, 0, 0, 0" in " ".join(out.split()).replace(" ,", ",")


def test_a_file_compressed_as_written_stays_with_its_process(tmp_path: Path) -> None:
    w = TrialWriter(tmp_path / "p.h5", root_attrs(), truth=True, timing=False, storage=AS_WRITTEN)
    with pytest.raises(ValueError, match="compressed as written"):
        w.detach()
    w.flush()
    w.abandon()
    with pytest.raises(ValueError, match="compressed as written"):
        TrialWriter.reopen(tmp_path / "p.h5")


def test_only_the_simulated_plants_writer_thread_compresses_as_it_writes() -> None:
    from exo_cli.run.session import file_storage

    assert file_storage("sim", in_process=False) is AS_WRITTEN
    assert file_storage("sim", in_process=True) is STORAGE  # its files are handed to another process
    assert file_storage("rig", in_process=False) is STORAGE and file_storage("rig", in_process=True) is STORAGE
    assert not STORAGE.as_written


def test_a_stream_written_compressed_reads_back_whole(tmp_path: Path) -> None:
    """``/streams/<name>`` written whole (exo attach, the simulated subject's EMG): its chunks
    compressed as written, the last one by finish(); every row back, dtypes kept."""
    from exo_cli.trial.streams import StreamAppender, StreamMeta, read_stream, write_stream

    meta = StreamMeta("emg", "EMG", "emg-1", 2000.0, ("a", "b", "c"), ("V", "V", "V"))
    n = 2 * 4096 + 123
    data = _values(np.float32, (n, 3), 4)
    tl = 100.0 + np.arange(n) / 2000.0
    with h5py.File(tmp_path / "s.h5", "w") as f:
        write_stream(f, meta, data, tl, tl - 100.0, compressed=True)
        app = StreamAppender.create(f, StreamMeta("emg2", "EMG", "emg-2", 2000.0, ("a",), ("V",)), compressed=True)
        app.append(data[:, :1], tl, tl)
        assert f["streams/emg2/data"].shape[0] == 2 * 4096  # whole chunks until finish()
        app.finish()
        assert all(f["streams/emg"][k].compression == "gzip" for k in ("data", "time", "time_lsl"))
    got = read_stream(tmp_path / "s.h5", "emg")
    assert got.data.dtype == np.float32 and got.data.tobytes() == data.tobytes()
    assert got.time_lsl.tobytes() == tl.tobytes()
    assert read_stream(tmp_path / "s.h5", "emg2").data.tobytes() == data[:, :1].tobytes()
