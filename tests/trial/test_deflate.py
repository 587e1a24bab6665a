"""Chunks deflated while the trial is written (exo_cli.trial.deflate): the closed file is the one
the copy at close makes without them, chunk for chunk; a wrong chunk is caught; a helper that
dies costs nothing but time."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from test_compress_on_close import _attrs, _blocks, _datasets

from exo_cli.trial import deflate
from exo_cli.trial import writer as writer_mod
from exo_cli.trial.writer import CHUNK_ROWS, TrialWriter


def _write(path: Path, blocks: dict[str, dict[str, np.ndarray]], step: int) -> TrialWriter:
    w = TrialWriter(path, _attrs(), truth=True, timing=False, deflate_ahead=True)
    n = len(blocks["signals"]["time"])
    for i in range(0, n, step):
        w.append({g: {k: v[i : i + step] for k, v in b.items()} for g, b in blocks.items()})
        w.flush()
    return w


def _chunks(path: Path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {}
    with h5py.File(path, "r") as f:
        for g in ("signals", "truth"):
            for k, ds in f[g].items():
                out[f"{g}/{k}"] = [
                    ds.id.read_direct_chunk((i * CHUNK_ROWS,))[1] for i in range(-(-ds.shape[0] // CHUNK_ROWS))
                ]
    return out


def test_the_file_is_the_one_compressed_at_close(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    blocks = _blocks(5 * CHUNK_ROWS + 321)  # a partial last chunk, drains not aligned to chunks
    made: list[dict[str, list[bytes]]] = []
    collect = deflate.ChunkDeflater.collect

    def spy(self: deflate.ChunkDeflater, timeout_s: float = 30.0) -> dict[str, list[bytes]]:
        made.append(collect(self, timeout_s))
        return made[-1]

    monkeypatch.setattr(deflate.ChunkDeflater, "collect", spy)
    _write(tmp_path / "with.h5", blocks, 1700).close("complete")
    assert made and len(made[0]["signals/force"]) == 5  # the helper made every whole chunk
    monkeypatch.setattr(writer_mod, "ChunkDeflater", lambda *a: None)
    _write(tmp_path / "without.h5", blocks, 1700).close("complete")

    a, b = _datasets(tmp_path / "with.h5"), _datasets(tmp_path / "without.h5")
    assert a.keys() == b.keys()
    for name, (data, attrs, compression) in a.items():
        other = b[name]
        assert compression == other[2] and attrs.keys() == other[1].keys(), name
        assert data.dtype == other[0].dtype and data.tobytes() == other[0].tobytes(), name  # NaN for NaN
    # the stored bytes too: the helper's chunks are HDF5's own shuffle + deflate
    assert _chunks(tmp_path / "with.h5") == _chunks(tmp_path / "without.h5")


def test_a_wrong_chunk_leaves_the_file_uncompressed_and_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    collect = deflate.ChunkDeflater.collect

    def corrupt(self: deflate.ChunkDeflater, timeout_s: float = 30.0) -> dict[str, list[bytes]]:
        out = collect(self, timeout_s)
        out["signals/force"][2] = out["signals/force"][1]  # a valid chunk, of other samples
        return out

    monkeypatch.setattr(deflate.ChunkDeflater, "collect", corrupt)
    blocks = _blocks(4 * CHUNK_ROWS)
    _write(tmp_path / "t.h5", blocks, 1000).close("complete")
    assert "kept uncompressed" in capsys.readouterr().err
    with h5py.File(tmp_path / "t.h5", "r") as f:
        assert f["signals/force"].compression is None
        got = f["signals/force"][()]
    want = writer_mod.as_stored(blocks)["signals"]["force"]
    assert got.tobytes() == np.asarray(want).tobytes()


def test_a_helper_that_dies_costs_only_time(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    blocks = _blocks(6 * CHUNK_ROWS)
    w = TrialWriter(tmp_path / "t.h5", _attrs(), truth=True, timing=False, deflate_ahead=True)
    half = 3 * CHUNK_ROWS
    w.append({g: {k: v[:half] for k, v in b.items()} for g, b in blocks.items()})
    deflater: Any = w._deflater
    assert deflater is not None and deflater._proc is not None
    deflater._proc.kill()  # the helper dies mid-trial
    deflater._proc.wait(10)
    w.append({g: {k: v[half:] for k, v in b.items()} for g, b in blocks.items()})
    w.close("complete")
    assert not w.notes
    with h5py.File(tmp_path / "t.h5", "r") as f:
        assert f["signals/force"].compression == "gzip"
        got = f["signals/force"][()]
    assert got.tobytes() == np.asarray(writer_mod.as_stored(blocks)["signals"]["force"]).tobytes()


def test_a_reopened_file_is_compressed_at_close(tmp_path: Path) -> None:
    """The rig's writer process (a reopened file) has no helper: its file is compressed at close."""
    blocks = _blocks(2 * CHUNK_ROWS)
    w = _write(tmp_path / "t.h5", blocks, CHUNK_ROWS)
    w.detach()
    again = TrialWriter.reopen(tmp_path / "t.h5")
    assert again._deflater is None
    again.close("complete")
    with h5py.File(tmp_path / "t.h5", "r") as f:
        assert f["signals/force"].compression == "gzip" and f["signals/force"].shape == (2 * CHUNK_ROWS,)
