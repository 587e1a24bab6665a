"""SIGTERM and Ctrl-C stop a trial safely (mode 0, file closed as aborted); a write that fails
mid-trial stops the motor first and then says why; SIGKILL leaves a readable `running` file."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from exo_cli.errors import ExoError
from exo_cli.protocol import load_protocol
from exo_cli.run.session import SessionOptions, run_session
from exo_cli.trial import writer as writer_mod
from exo_cli.trial.layout import CHUNK_ROWS
from exo_cli.trial.reader import load_trial

EXO = [sys.executable, "-m", "exo_cli"]


def start(protocol_path: Path, out: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [*EXO, "run-trial", str(protocol_path), "--subject", "all", "--cycles", "40", "--out", str(out), "-q"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def wait_for_rows(out: Path, proc: subprocess.Popen[bytes], timeout_s: float = 60.0) -> None:
    """Wait until the trial is running and has flushed some samples."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        for f in out.glob("*.h5"):
            try:
                with h5py.File(f, "r", locking=False) as h:
                    if h["signals/time"].shape[0] > 2000:
                        return
            except (OSError, KeyError):
                pass
        time.sleep(0.05)
    raise AssertionError("the trial did not start")


@pytest.mark.parametrize(("sig", "name"), [(signal.SIGTERM, "SIGTERM"), (signal.SIGINT, "SIGINT")])
def test_signal_stops_safely(sig: int, name: str, protocol_path: Path, tmp_path: Path) -> None:
    proc = start(protocol_path, tmp_path)
    wait_for_rows(tmp_path, proc)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert b"Traceback" not in err
    files = sorted(tmp_path.glob("*.h5"))
    assert len(files) == 3
    for f in files:
        trial = load_trial(f)
        assert trial.status == "aborted"
        assert f"stopped by {name}" in trial.attrs["abort_reason"]
        assert any(e.kind == "interrupt" for e in trial.events)
        mode = trial.signals["drive_mode"]
        stop = np.flatnonzero(mode[1000:] == 0)[0] + 1000
        assert np.all(mode[stop:] == 0)
        assert (len(mode) - stop) >= 100  # 100 ms of mode 0 at 1 kHz
        assert trial.n_samples < 40 * 8000  # it did stop early


def test_sigkill_leaves_a_readable_running_file(protocol_path: Path, tmp_path: Path) -> None:
    proc = start(protocol_path, tmp_path)
    wait_for_rows(tmp_path, proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    for f in sorted(tmp_path.glob("*.h5")):
        with h5py.File(f, "r") as h:
            assert h.attrs["status"] == "running"
            n = h["signals/time"].shape[0]
            assert all(h[f"signals/{k}"].shape[0] == n for k in h["signals"])
        if shutil.which("h5dump"):
            subprocess.run(["h5dump", "-H", str(f)], check=True, capture_output=True)
        assert load_trial(f).status == "running"


def test_write_failure_stops_the_motor_first(
    protocol_path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = {"n": 0}
    real_append = writer_mod.TrialWriter.append

    def failing_append(self, blocks):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] > 1:
            raise OSError(28, "No space left on device")
        return real_append(self, blocks)

    monkeypatch.setattr(writer_mod.TrialWriter, "append", failing_append)
    proto = load_protocol(protocol_path)
    events: list[tuple[str, str]] = []
    with pytest.raises(ExoError, match="the motor was stopped first") as err:
        run_session(
            proto,
            [proto.subject("S1")],
            SessionOptions(cycles=10, out=tmp_path, flush_interval_s=0.01),
            on_event=lambda b, t, k, kind, msg: events.append((kind, msg)),
        )
    assert "write-failure" in [k for k, _ in events]
    f = next(tmp_path.glob("*.h5"))
    trial = load_trial(f)  # what was written before the failure is still readable
    # closed whole, with the rows of the one flush that succeeded (the first append)
    assert trial.status == "aborted" and "disk is full" in trial.attrs["abort_reason"]
    assert trial.n_samples > 0
    assert "write-failure" in [e.kind for e in trial.events]
    assert err.value.exit_code == 4 and "disk is full" in str(err.value)


def test_output_folder_that_cannot_be_written(protocol_path: Path, tmp_path: Path) -> None:
    if os.geteuid() == 0:
        target = Path("/proc/exo-cannot-write")
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        target = ro / "sub"
    from typer.testing import CliRunner

    from exo_cli.cli.main import app

    res = CliRunner().invoke(
        app, ["run-trial", str(protocol_path), "-s", "S1", "--cycles", "1", "--out", str(target), "-q"]
    )
    assert res.exit_code != 0
    assert "Traceback" not in res.output
    assert str(target) in res.output


def _rows(out: Path) -> int:
    for f in out.glob("*.h5"):
        try:
            with h5py.File(f, "r", locking=False) as h:
                return int(h["signals/time"].shape[0])
        except (OSError, KeyError):
            pass
    return 0


@pytest.fixture(scope="module")
def reference_s1(protocol_path: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The trial the kills below interrupt, run to its end (the simulated plant is deterministic)."""
    out = tmp_path_factory.mktemp("reference")
    cmd = [*EXO, "run-trial", str(protocol_path), "-s", "S1", "--cycles", "5", "--seed", "3", "--out", str(out), "-q"]
    subprocess.run(cmd, check=True, capture_output=True, timeout=600)
    return next(out.glob("*.h5"))


@pytest.mark.parametrize("after_rows", [1, 5000, 23000])
def test_a_killed_trial_equals_the_trial_run_to_its_end(
    after_rows: int, reference_s1: Path, protocol_path: Path, tmp_path: Path
) -> None:
    """SIGKILL once the file holds ``after_rows`` samples: what the file keeps is, sample for
    sample, what the same trial writes when it is not killed (a chunk rewritten by a flush must
    never end up holding another dataset's bytes)."""
    cmd = [*EXO, "run-trial", str(protocol_path), "-s", "S1", "--cycles", "5", "--seed", "3", "--out", str(tmp_path)]
    proc = subprocess.Popen([*cmd, "-q"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        while _rows(tmp_path) < after_rows:
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    (f,) = tmp_path.glob("*.h5")
    with h5py.File(f, "r") as h:
        assert h.attrs["status"] == "running"
        # compressed as written: whole chunks only, the last one's rows were in memory
        assert h["signals/force"].compression == "gzip"
        on_file = int(h["signals/time"].shape[0])
        assert on_file % CHUNK_ROWS == 0
    with h5py.File(reference_s1, "r") as h:  # the trial that closed was compressed
        assert all(h[g][k].compression == "gzip" for g in ("signals", "truth") for k in h[g])
    killed, ref = load_trial(f), load_trial(reference_s1)
    assert killed.status == "running" and ref.status == "complete"
    assert killed.n_samples == on_file >= after_rows  # nothing of the last flush lost
    assert not killed.warnings
    for group in ("signals", "truth"):
        mine, theirs = getattr(killed, group), getattr(ref, group)
        assert mine is not None and theirs is not None
        for name, arr in mine.items():
            want = theirs[name][: killed.n_samples]
            assert np.array_equal(arr, want, equal_nan=arr.dtype.kind == "f"), f"/{group}/{name}"
