"""A disk that is full at the moment the trial files close (the last, partly filled chunk of a
file compressed as written cannot be written): the run still ends in one sentence with exit
status 4, and every file is closed ``aborted`` with the rows its writer had put in it, whole
and readable; nothing propagates as a traceback."""

from __future__ import annotations

from pathlib import Path

import h5py
import pytest
from typer.testing import CliRunner, Result

from exo_cli.cli.main import app
from exo_cli.trial import chunks
from exo_cli.trial.full_disk import DiskFullError
from exo_cli.trial.layout import CHUNK_ROWS
from exo_cli.trial.reader import load_trial


def _full_at_close(monkeypatch: pytest.MonkeyPatch, *, times: int | None = None) -> None:
    """The last chunk's write fails on a full disk (``times`` times, or every time)."""
    real = chunks.ChunkAppender.finish
    failed = [0]

    def finish(self: chunks.ChunkAppender) -> None:
        if self.pending.shape[0] and (times is None or failed[0] < times):
            failed[0] += 1
            raise DiskFullError()
        real(self)

    monkeypatch.setattr(chunks.ChunkAppender, "finish", finish)


def _run(protocol_path: Path, out: Path) -> Result:
    return CliRunner().invoke(
        app, ["run-trial", str(protocol_path), "-s", "all", "--cycles", "1", "--no-stream", "-q", "-o", str(out)]
    )


def test_a_disk_full_when_the_files_close_is_one_sentence_and_files_kept(
    protocol_path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _full_at_close(monkeypatch)
    out = tmp_path / "trials"
    res = _run(protocol_path, out)
    assert res.exit_code == 4, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    text = res.output.strip()
    assert "Traceback" not in text and "the disk is full" in text
    assert len(text.splitlines()) == 1, text
    files = sorted(out.glob("*.h5"))
    assert len(files) == 3  # all three subjects' files, none lost
    for f in files:
        with h5py.File(f, "r") as h:
            assert h.attrs["status"] == "aborted"
            assert "disk is full" in str(h.attrs["abort_reason"])
            rows = int(h["signals/time"].shape[0])
        # the whole chunks written as the trial ran (one cycle of 8 s at 1 kHz holds several)
        assert rows > 0 and rows % CHUNK_ROWS == 0
        trial = load_trial(f)
        assert trial.signals["time"].shape[0] == rows


def test_a_disk_full_once_at_close_closes_every_file_whole_from_the_reserve(
    protocol_path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _full_at_close(monkeypatch, times=1)
    out = tmp_path / "trials"
    res = _run(protocol_path, out)
    assert res.exit_code == 0, res.output
    assert "the disk filled as the trial files closed" in res.output
    files = sorted(out.glob("*.h5"))
    assert len(files) == 3
    for f in files:
        with h5py.File(f, "r") as h:
            assert h.attrs["status"] == "complete"
            rows = int(h["signals/time"].shape[0])
        assert rows % CHUNK_ROWS != 0  # the last, partly filled chunk was written too
        assert load_trial(f).signals["time"].shape[0] == rows
