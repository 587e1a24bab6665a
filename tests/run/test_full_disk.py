"""A disk that fills during a trial, on a real (tmpfs) file system: the motor stops first, one
sentence, exit status 4, no traceback, no crash; the file holds every sample up to its last good
flush, opens in h5py and h5dump, and ``exo analyze`` reports it aborted and analyses its complete
cycles. A trial that cannot fit is refused before anything is written (exit 2)."""

from __future__ import annotations

import contextlib
import errno
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np
import pytest

from exo_cli.trial.reader import load_trial

EXO = [sys.executable, "-m", "exo_cli"]


@contextlib.contextmanager
def tmpfs(folder: Path, size: str) -> Iterator[Path]:
    """A tmpfs of ``size`` mounted at ``folder`` (root only); skips the test where it cannot."""
    folder.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root and mount(8): the full-disk test cannot run here")
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)], capture_output=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({res.stderr.decode().strip() or res.returncode})")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)


def rows_in(path: Path) -> int:
    try:
        with h5py.File(path, "r", locking=False) as f:
            return int(f["signals/time"].shape[0])
    except (OSError, KeyError):
        return 0


def test_a_disk_that_fills_during_a_trial(protocol_path: Path, tmp_path: Path) -> None:
    args = ["run-trial", str(protocol_path), "-s", "S1", "--cycles", "10", "-q"]
    # 32 MB: the 10-cycle trial is written uncompressed (14 MB) and compressed when it closes; the
    # disk-space check budgets both (25.6 MB since force_ref_law and the EMG stream)
    with tmpfs(tmp_path / "disk", "32m") as disk:
        proc = subprocess.Popen([*EXO, *args, "--out", str(disk)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        deadline = time.monotonic() + 120
        trial = None
        while time.monotonic() < deadline and proc.poll() is None:
            files = list(disk.glob("*.h5"))
            if files and rows_in(files[0]) > 14_000:  # past the first cycle (ticks 2500-10800)
                trial = files[0]
                break
            time.sleep(0.02)
        assert trial is not None, proc.communicate()[1]
        # another program takes the disk: leave the trial a few hundred kB
        free = shutil.disk_usage(disk).free
        with open(disk / "filler", "wb", buffering=0) as fill:
            want = max(0, free - 300_000)
            try:
                short = fill.write(bytes(want)) < want
            except OSError as err:
                assert err.errno == errno.ENOSPC
                short = True
            if short:  # the trial took more than 300 kB meanwhile (a busy machine): give them back
                fill.truncate(max(0, os.fstat(fill.fileno()).st_size - 300_000))
        # the rows of every flush a reader sees while the writer goes on into the full disk: the
        # last good flush holds at least the last of them
        seen = 0
        while proc.poll() is None and time.monotonic() < deadline + 180:
            seen = max(seen, rows_in(trial))
            time.sleep(0.005)
        _, err = proc.communicate(timeout=300)
        text = err.decode()
        assert proc.returncode == 4, (proc.returncode, text)  # not 139 (a segfault), not 1
        assert "Traceback" not in text and "Segmentation" not in text
        errors = [line for line in text.splitlines() if line.startswith("error:")]
        assert len(errors) == 1 and "the disk is full" in errors[0] and "motor was stopped first" in errors[0]
        assert "write-failure" in text  # the stop, reported as it happened
        assert not list(disk.glob(".exo-reserve-*"))  # the reserve was given back
        assert not re.search(r"kept \d+ of the \d+ samples", errors[0]), text  # none of the last flush lost

        t = load_trial(trial)
        assert t.status == "aborted" and "disk is full" in t.attrs["abort_reason"]
        assert [e.kind for e in t.events][-1] == "write-failure"
        n = t.n_samples
        assert n > 14_000 and n >= seen, (n, seen)  # every sample of the last good flush
        assert "lost" not in t.attrs["abort_reason"]
        with h5py.File(trial, "r") as f:  # every dataset cut to the same last good flush
            assert {f[f"{g}/{k}"].shape[0] for g in ("signals", "truth") for k in f[g]} == {n}
        if shutil.which("h5dump"):
            subprocess.run(["h5dump", "-H", str(trial)], check=True, capture_output=True)
            dump = subprocess.run(
                ["h5dump", "-d", "/signals/force", "-s", str(n - 3), "-c", "3", str(trial)],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
            assert "DATA" in dump

        # every sample it holds is the one the same trial writes on a roomy disk
        ref_dir = tmp_path / "ref"
        ref = subprocess.run([*EXO, *args, "--out", str(ref_dir)], capture_output=True, text=True, timeout=300)
        assert ref.returncode == 0, ref.stderr
        full = load_trial(next(ref_dir.glob("*.h5")))
        assert full.truth is not None and t.truth is not None
        for block, ref_block in ((t.signals, full.signals), (t.truth, full.truth)):
            for key, values in block.items():
                np.testing.assert_array_equal(values, ref_block[key][:n], err_msg=key)

        analysis = subprocess.run([*EXO, "analyze", str(trial)], capture_output=True, text=True, timeout=300)
        assert analysis.returncode == 0, analysis.stderr
        said = analysis.stdout + analysis.stderr
        assert "was aborted (the disk is full" in said and "complete cycles" in said


def test_a_trial_that_cannot_fit_is_refused_before_anything_is_written(protocol_path: Path, tmp_path: Path) -> None:
    with tmpfs(tmp_path / "small", "4m") as disk:
        res = subprocess.run(
            [*EXO, "run-trial", str(protocol_path), "-s", "S1", "--cycles", "100000", "--out", str(disk / "t"), "-q"],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert res.returncode == 2, res.stderr
        assert "Traceback" not in res.stderr
        (line,) = [x for x in res.stderr.splitlines() if x.startswith("error:")]
        assert str(disk / "t") in line and "MB free" in line and re.search(r"need about [0-9.]+ GB", line)
        assert not (disk / "t").exists()  # not even the folder
        assert not list(disk.iterdir())


def test_a_disk_that_fills_under_the_writer_process(protocol_path: Path, tmp_path: Path) -> None:
    """The rig's writer (its own process, over shared memory): the same outcome."""
    from exo_cli.errors import ExoError
    from exo_cli.protocol import load_protocol
    from exo_cli.run.session import SessionOptions, run_session

    with tmpfs(tmp_path / "disk", "32m") as disk:
        proto = load_protocol(protocol_path)
        filled: list[int] = []

        def progress(k: int, cycle: int, phase: int) -> None:
            if k >= 30_000 and not filled:  # another program takes the disk mid-trial
                # once the writer process has flushed some rows (unpaced, the loop can reach
                # tick 30 000 before its first flush: the file then held none to check)
                deadline = time.monotonic() + 10.0
                while time.monotonic() < deadline and sum(p.stat().st_size for p in disk.glob("*.h5")) < 2_000_000:
                    time.sleep(0.01)
                free = shutil.disk_usage(disk).free
                # the writer process goes on writing meanwhile: it may fill the disk first
                with open(disk / "filler", "wb") as fill, contextlib.suppress(OSError):
                    fill.write(bytes(max(0, free - 200_000)))
                filled.append(k)

        events: list[str] = []
        with pytest.raises(ExoError) as err:
            run_session(
                proto,
                [proto.subject("S1")],
                SessionOptions(cycles=10, out=disk, writer="process"),
                progress=progress,
                on_event=lambda b, t, k, kind, msg: events.append(kind),
            )
        assert filled and err.value.exit_code == 4, err.value
        assert "the disk is full" in str(err.value) and "motor was stopped first" in str(err.value)
        assert not re.search(r"kept \d+ of the \d+ samples", str(err.value)), err.value  # none of them lost
        assert "write-failure" in events
        (path,) = disk.glob("*.h5")
        t = load_trial(path)
        assert t.status == "aborted" and "disk is full" in t.attrs["abort_reason"]
        assert t.n_samples > 0 and t.events[-1].kind == "write-failure"
        assert "lost" not in t.attrs["abort_reason"]
        mode = t.signals["drive_mode"]
        assert np.any(mode != 0)
