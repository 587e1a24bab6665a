"""/streams/<name> of design/emg.md: written whole or block by block, read back validated."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from exo_cli.errors import TrialFileError
from exo_cli.trial.streams import (
    StreamAppender,
    StreamMeta,
    count_gaps,
    read_stream,
    safe_name,
    stream_names,
    write_stream,
)
from exo_cli.trial.writer import compress_file

META = StreamMeta(
    name="emg",
    type="EMG",
    source_id="amp-42",
    nominal_rate_hz=2000.0,
    channel_labels=("LT_L1_L", "LT_L1_R"),
    channel_units=("V", "V"),
    info_xml="<info><name>emg</name></info>",
    muscles=("longissimus thoracis", "longissimus thoracis"),
    sides=("left", "right"),
    levels=("L1", "L1"),
)


def _block(n: int, t0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    tl = t0 + np.arange(n) / 2000.0
    data = np.random.default_rng(0).normal(size=(n, 2)).astype(np.float32) * 1e-4
    return data, tl, tl - 100.0


def test_write_whole_and_read_back(tmp_path: Path) -> None:
    path = tmp_path / "t.h5"
    data, tl, tt = _block(5000, 100.0)
    with h5py.File(path, "w") as f:
        write_stream(f, META, data, tl, tt, [(100.0, 0.25), (105.0, 0.25)])
    s = read_stream(path, "emg")
    assert s.meta == META
    assert s.data.dtype == np.float32 and s.data.shape == (5000, 2)
    np.testing.assert_array_equal(s.data, data)
    np.testing.assert_array_equal(s.time_lsl, tl)
    np.testing.assert_array_equal(s.time, tt)
    assert s.clock_offsets.shape == (2, 2)
    assert s.gaps == 0 and s.samples_expected == 5000
    assert stream_names(path) == ["emg"]


def test_append_in_blocks_counts_gaps_and_survives_compression(tmp_path: Path) -> None:
    path = tmp_path / "t.h5"
    with h5py.File(path, "w") as f:
        app = StreamAppender.create(f, META)
        d1, t1, tt1 = _block(3000, 100.0)
        app.append(d1, t1, tt1)
        f.flush()
        d2, t2, tt2 = _block(1000, 101.6)  # 0.1 s after the first block's end: one gap
        app.append(d2, t2, tt2)
        app.add_offsets([(101.0, 0.01)])
        app.set_expected(4000)
    with h5py.File(path, "a") as f:  # reopened by another writer: the gap count goes on
        app = StreamAppender.reopen(f, "emg")
        assert app.rows == 4000 and app.gaps == 1
        d3, t3, tt3 = _block(10, 200.0)
        app.append(d3, t3, tt3)
    assert compress_file(path) is None
    s = read_stream(path, "emg")
    assert s.samples == 4010 and s.gaps == 2 and s.samples_expected == 4000
    np.testing.assert_array_equal(s.data[3000:4000], d2)
    with h5py.File(path, "r") as f:
        assert f["streams/emg/data"].compression == "gzip"
        assert f["streams/emg/data"].attrs["filters"].startswith("shuffle, deflate")


def test_second_group_of_the_same_name_refused(tmp_path: Path) -> None:
    with h5py.File(tmp_path / "t.h5", "w") as f:
        StreamAppender.create(f, META)
        with pytest.raises(ValueError, match="exists already"):
            StreamAppender.create(f, META)


def test_bad_meta_refused() -> None:
    with pytest.raises(ValueError, match="units"):
        StreamMeta("x", "EMG", "s", 2000.0, ("a", "b"), ("V",))
    with pytest.raises(ValueError, match="muscles"):
        StreamMeta("x", "EMG", "s", 2000.0, ("a",), ("V",), muscles=("m",))
    with pytest.raises(ValueError, match="group"):
        StreamMeta("a/b", "EMG", "s", 2000.0, ("a",), ("V",))
    assert safe_name("Delsys/Trigno") == "Delsys_Trigno"


def test_gap_count() -> None:
    t = np.array([0.0, 0.001, 0.002, 0.0031, 0.010])
    assert count_gaps(t, 1000.0) == 1  # 1.1 ms is not a gap, 6.9 ms is
    assert count_gaps(t, 0.0) == 0


@pytest.mark.parametrize(
    ("damage", "says"),
    [
        (lambda g: g.__delitem__("time"), "/streams/emg/time is missing"),
        (lambda g: _replace(g, "time", np.zeros(7)), "unequal length"),
        (lambda g: _replace(g, "data", np.zeros((5000, 3), np.float32)), "3 columns but 2 channel labels"),
        (lambda g: _replace(g, "data", np.zeros((5000, 2), np.int16)), "not floating-point"),
        (lambda g: _replace(g, "time_lsl", np.full(5000, np.nan)), "not finite"),
        (lambda g: _replace(g, "time_lsl", np.arange(5000.0)[::-1].copy()), "goes backwards"),
        (lambda g: _replace(g, "clock_offsets", np.zeros((2, 3))), "clock_offsets has 3 columns"),
        (lambda g: g.attrs.__setitem__("gaps", -1), "'gaps' is not a count"),
        (lambda g: g.attrs.__setitem__("nominal_rate_hz", "fast"), "nominal_rate_hz"),
        (lambda g: g.attrs.__delitem__("channel_units"), "channel_units"),
        (lambda g: g.attrs.__setitem__("sides", np.array(["left"], dtype=h5py.string_dtype())), "one per channel"),
    ],
)
def test_damaged_stream_refused_in_one_sentence(tmp_path: Path, damage, says: str) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "t.h5"
    data, tl, tt = _block(5000, 100.0)
    with h5py.File(path, "w") as f:
        write_stream(f, META, data, tl, tt, [(100.0, 0.0)])
        damage(f["streams/emg"])
    with pytest.raises(TrialFileError) as err:
        read_stream(path, "emg")
    msg = str(err.value)
    assert says in msg and str(path) in msg and "\n" not in msg


def test_missing_stream_and_not_hdf5(tmp_path: Path) -> None:
    path = tmp_path / "t.h5"
    with h5py.File(path, "w"):
        pass
    assert stream_names(path) == []
    with pytest.raises(TrialFileError, match="no stream /streams/emg"):
        read_stream(path, "emg")
    bad = tmp_path / "x.h5"
    bad.write_bytes(b"not hdf5")
    with pytest.raises(TrialFileError, match="not a readable HDF5"):
        read_stream(bad, "emg")


def _replace(g: h5py.Group, key: str, value: np.ndarray) -> None:
    del g[key]
    g[key] = value
