"""Trial files are written uncompressed (crash-safe: a chunk is rewritten in place) and replaced
by a compressed copy when they close; a crashed file reads up to its readable rows."""

from __future__ import annotations

import errno
import warnings
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from trial_attrs import root_attrs

from exo_cli.trial import writer as writer_mod
from exo_cli.trial.reader import TrialFileWarning, load_trial
from exo_cli.trial.schema import STATUS_RUNNING, TRUTH
from exo_cli.trial.writer import CHUNK_ROWS, TrialWriter, as_stored, write_trial_file


def _attrs() -> dict[str, Any]:
    return root_attrs()


def _blocks(n: int, seed: int = 0) -> dict[str, dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    sig: dict[str, np.ndarray] = {
        "time": np.arange(n) / 1000.0,
        "trunk_angle": rng.normal(0, 0.5, n),
        "trunk_velocity": rng.normal(0, 1, n),
        "trunk_acceleration": rng.normal(0, 5, n),
        "force_ref": rng.uniform(0, 200, n),
        "force": rng.uniform(0, 200, n),
        "motor_current": rng.normal(0, 2, n),
        "motor_velocity": rng.normal(0, 50, n),
        "velocity_ref": rng.normal(0, 50, n),
        "current_ref": np.zeros(n),
        "cycle": (np.arange(n) // 3000).astype(np.int32),
        "phase": (np.arange(n) // 1500 % 2).astype(np.int8),
        "drive_mode": np.ones(n, dtype=np.int8),
        "motor_position": np.cumsum(rng.normal(0, 0.01, n)),
    }
    sig["force"][7] = np.nan  # a failed sensor's NaN must survive both copies
    truth = {ch.name: rng.normal(0, 1, n) for ch in TRUTH}
    return {"signals": sig, "truth": truth}


def _datasets(path: Path) -> dict[str, tuple[np.ndarray, dict[str, Any], str | None]]:
    out = {}
    with h5py.File(path, "r") as f:

        def visit(name: str, obj: Any) -> None:
            if isinstance(obj, h5py.Dataset):
                out[name] = (obj[()], dict(obj.attrs), obj.compression)

        f.visititems(visit)
    return out


def test_a_running_file_is_uncompressed_and_the_closed_file_compressed_and_equal(tmp_path: Path) -> None:
    n = 5 * CHUNK_ROWS + 77
    blocks = _blocks(n)
    w = TrialWriter(tmp_path / "t.h5", _attrs(), truth=True, timing=False)
    stored = w.append({g: {k: v[: n // 2] for k, v in b.items()} for g, b in blocks.items()})
    stored2 = w.append({g: {k: v[n // 2 :] for k, v in b.items()} for g, b in blocks.items()})
    w.add_events([(0.5, 500, "fault", "a test event")])
    w.add_clock(0.0, 123.25)
    w.set_group_attrs("tare", {"force_offset_n": 1.5})
    w.flush()
    with h5py.File(w.path, "r") as f:  # while running: chunked, no filter
        assert f.attrs["status"] == STATUS_RUNNING
        assert f["signals/force"].chunks == (CHUNK_ROWS,) and f["signals/force"].compression is None
        assert f["signals/force"].attrs["filters"].startswith("none while the trial runs")
    running = _datasets(w.path)
    w.close("complete")
    assert w.notes == []
    closed = _datasets(w.path)
    assert set(closed) == set(running)
    for name, (data, attrs, compression) in closed.items():
        assert compression == "gzip", name
        before, before_attrs, _ = running[name]
        assert data.dtype == before.dtype and data.tobytes() == before.tobytes(), name
        assert {k: v for k, v in attrs.items() if k != "filters"} == {
            k: v for k, v in before_attrs.items() if k != "filters"
        }
    with h5py.File(w.path, "r") as f:
        assert f["signals/force"].shuffle and f["signals/force"].chunks == (CHUNK_ROWS,)
        assert f["signals/force"].attrs["filters"].startswith("shuffle, deflate 4; rounded")
        assert f["tare"].attrs["force_offset_n"] == 1.5 and f.attrs["status"] == "complete"
    trial = load_trial(w.path)
    want = np.concatenate([stored["signals"]["force"], stored2["signals"]["force"]])
    assert np.array_equal(trial.signals["force"], want, equal_nan=True) and np.isnan(trial.signals["force"][7])
    assert [e.message for e in trial.events] == ["a test event"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.h5"]  # no copy or .part left behind


def test_write_trial_file_closes_compressed_with_the_stored_values(tmp_path: Path) -> None:
    blocks = _blocks(3000)
    path = write_trial_file(tmp_path / "w.h5", _attrs(), blocks["signals"], truth=blocks["truth"])
    trial = load_trial(path)
    want = as_stored(blocks)
    for g in ("signals", "truth"):
        got = getattr(trial, g)
        for k, v in want[g].items():
            assert np.array_equal(got[k], np.asarray(v, dtype=got[k].dtype), equal_nan=got[k].dtype.kind == "f"), k
    with h5py.File(path, "r") as f:
        assert all(f["signals"][k].compression == "gzip" for k in f["signals"])


@pytest.mark.parametrize("failure", ["no-room-to-start", "disk-full", "bad-copy"])
def test_a_file_that_cannot_be_compressed_is_kept_uncompressed(
    failure: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    real_write = writer_mod._write_compressed

    def no_room(src: Path, dst: Path, storage: writer_mod.Storage) -> None:
        real_write(src, dst, storage)  # part of the copy reaches the disk, then it is full
        raise OSError(errno.ENOSPC, "No space left on device")

    def bad_copy(a: Path, b: Path) -> None:
        raise OSError("the compressed copy of /signals/force reads back different samples")

    if failure == "no-room-to-start":  # less free than copy_room(): the copy is not started
        usage = writer_mod.shutil.disk_usage(tmp_path)
        monkeypatch.setattr(writer_mod.shutil, "disk_usage", lambda p: usage._replace(free=1 << 20))
        monkeypatch.setattr(writer_mod, "_write_compressed", lambda *a: pytest.fail("copy started"))
    elif failure == "disk-full":
        monkeypatch.setattr(writer_mod, "_write_compressed", no_room)
    else:
        monkeypatch.setattr(writer_mod, "_check_copy", bad_copy)
    blocks = _blocks(2500)
    w = TrialWriter(tmp_path / "t.h5", _attrs(), truth=True, timing=False)
    w.append(blocks)
    w.close("complete")
    (note,) = w.notes
    assert str(w.path) in note and "kept uncompressed" in note
    assert ("no room" in note) == (failure != "bad-copy")
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "kept uncompressed" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.h5"]  # the partial copy is removed
    trial = load_trial(w.path)  # complete, valid, every sample
    assert trial.status == "complete" and trial.n_samples == 2500
    assert np.array_equal(trial.signals["force"], as_stored(blocks)["signals"]["force"], equal_nan=True)
    with h5py.File(w.path, "r") as f:
        assert f["signals/force"].compression is None


def test_a_crashed_file_with_an_unreadable_tail_is_cut_to_its_readable_rows(tmp_path: Path) -> None:
    """A file whose writer died may hold a dataset whose last chunk does not read back (what a
    compressing writer left; trial files written since are uncompressed while running): the reader
    returns the rows every dataset reads, with a warning, not an error."""
    n = 3 * CHUNK_ROWS + 100
    blocks = _blocks(n)
    path = write_trial_file(tmp_path / "c.h5", _attrs(), blocks["signals"], truth=blocks["truth"], status="running")
    with h5py.File(path, "r+") as f:  # /signals/force as a compressing writer stored it
        data = f["signals/force"][()]
        attrs = dict(f["signals/force"].attrs)
        del f["signals/force"]
        ds = f["signals"].create_dataset(
            "force", data=data, maxshape=(None,), chunks=(CHUNK_ROWS,), shuffle=True, compression="gzip"
        )
        for k, v in attrs.items():
            ds.attrs[k] = v
        last = ds.id.get_chunk_info(ds.id.get_num_chunks() - 1)
    with open(path, "r+b") as raw:  # its last chunk now holds other bytes
        raw.seek(last.byte_offset)
        raw.write(b"\xff" * last.size)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        trial = load_trial(path)
    assert trial.status == "running" and trial.n_samples == 3 * CHUNK_ROWS
    assert all(len(v) == 3 * CHUNK_ROWS for v in (*trial.signals.values(), *(trial.truth or {}).values()))
    assert np.array_equal(trial.signals["force"], data[: 3 * CHUNK_ROWS], equal_nan=True)
    (w,) = [c for c in caught if issubclass(c.category, TrialFileWarning)]
    assert str(path) in str(w.message) and "/signals/force" in str(w.message) and trial.warnings == [str(w.message)]


def test_a_crashed_file_with_datasets_of_unequal_length_is_cut_and_says_so(tmp_path: Path) -> None:
    """A kill inside a flush can leave some datasets grown and the others not: every sample reads
    back, and the warning says the shortest dataset holds fewer samples, not that it cannot be read
    past them (the wording of an unreadable tail, above)."""
    n = 2 * CHUNK_ROWS + 300
    blocks = _blocks(n)
    path = write_trial_file(tmp_path / "u.h5", _attrs(), blocks["signals"], truth=blocks["truth"], status="running")
    with h5py.File(path, "r+") as f:
        f["signals/motor_current"].resize((n - 200,))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        trial = load_trial(path)
    assert trial.status == "running" and trial.n_samples == n - 200
    assert all(len(v) == n - 200 for v in (*trial.signals.values(), *(trial.truth or {}).values()))
    (w,) = [c for c in caught if issubclass(c.category, TrialFileWarning)]
    assert f"'/signals/motor_current' holds only {n - 200} samples" in str(w.message), w.message
    assert "read back" not in str(w.message)


def test_a_closed_file_with_an_unreadable_chunk_is_still_refused(tmp_path: Path) -> None:
    blocks = _blocks(2 * CHUNK_ROWS)
    path = write_trial_file(tmp_path / "d.h5", _attrs(), blocks["signals"])
    with h5py.File(path, "r") as f:
        ds = f["signals/force"]
        last = ds.id.get_chunk_info(ds.id.get_num_chunks() - 1)
    with open(path, "r+b") as raw:
        raw.seek(last.byte_offset)
        raw.write(b"\xff" * last.size)
    from exo_cli.errors import TrialFileError

    with pytest.raises(TrialFileError, match="damaged HDF5 content"):
        load_trial(path)


def test_a_timing_block_from_before_prefetch_was_recorded_is_written_with_it_unknown(tmp_path: Path) -> None:
    """write_trial_file (converters, tests) with /timing's first three columns only: the file has
    /timing/prefetch, NaN (not measured), and the given columns as they were."""
    from exo_cli.analysis.synthetic import SyntheticSpec, synthetic_attrs, synthetic_signals
    from exo_cli.trial.reader import load_trial
    from exo_cli.trial.writer import write_trial_file

    spec = SyntheticSpec(cycles=1)
    sig = synthetic_signals(spec)
    n = sig["time"].size
    timing = {"period": np.full(n, 1e-3), "compute": np.full(n, 5e-5), "lateness": np.zeros(n)}
    path = write_trial_file(tmp_path / "old.h5", synthetic_attrs(spec, plant="rig", seed=-1), sig, timing=timing)
    tim = load_trial(path).timing
    assert tim is not None and np.all(np.isnan(tim["prefetch"]))
    assert np.array_equal(tim["compute"], timing["compute"]) and np.array_equal(tim["period"], timing["period"])


def test_a_file_compressed_already_is_not_copied_again(tmp_path: Path) -> None:
    """A closed file to which a hook added datasets written compressed (the simulated subject's
    EMG on the writer process's files) is left as it is; one with a dataset added uncompressed is
    copied, compressed."""
    w = TrialWriter(tmp_path / "t.h5", _attrs(), truth=True, timing=False)
    w.append(_blocks(2500))
    w.close("complete")
    with h5py.File(w.path, "a") as f:
        f.create_dataset("extra/packed", data=np.arange(5000.0), chunks=(1024,), shuffle=True, compression="gzip")
    before = w.path.stat().st_ino
    assert writer_mod.compress_file(w.path) is None
    assert w.path.stat().st_ino == before  # not replaced
    with h5py.File(w.path, "a") as f:
        f.create_dataset("extra/plain", data=np.arange(5000.0), chunks=(1024,), maxshape=(None,))
    assert writer_mod.compress_file(w.path) is None
    assert w.path.stat().st_ino != before
    with h5py.File(w.path, "r") as f:
        assert f["extra/plain"].compression == "gzip" and np.array_equal(f["extra/plain"][()], np.arange(5000.0))
