"""The trial writer in its own process: every row reaches the file, whichever side dies."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from trial_attrs import root_attrs

from exo_cli.errors import ExoError
from exo_cli.protocol import load_protocol
from exo_cli.resources import resource_path
from exo_cli.run.session import SessionOptions, run_session
from exo_cli.trial.reader import load_trial
from exo_cli.trial.schema import SIGNALS
from exo_cli.trial.writer import SampleBuffer, TrialWriter
from exo_cli.trial.writer_process import PARENT_DIED, ProcessWriter


def attrs(subject: str) -> dict[str, object]:
    return root_attrs("rig", subject)


def fill(buffer: SampleBuffer, start: int, stop: int) -> None:
    """Rows a loop would record: time = k ms, every other channel a function of k."""
    for k in range(start, stop):
        buffer.data["signals"][:, k, :] = np.arange(len(SIGNALS)) + k
        buffer.data["signals"][:, k, 0] = k * 1e-3
        buffer.count = k + 1


def open_writer(tmp_path: Path, batch: int = 2, capacity: int = 5000) -> tuple[ProcessWriter, SampleBuffer, list[Path]]:
    buffer = SampleBuffer.allocate(batch, capacity, ["signals", "timing"], shared=True)
    paths = [tmp_path / f"t{b}.h5" for b in range(batch)]
    writers = [TrialWriter(p, attrs(f"S{b}"), truth=False, timing=True) for b, p in enumerate(paths)]
    pw = ProcessWriter(writers, buffer, interval_s=0.05)
    pw.start()
    return pw, buffer, paths


def test_a_shared_buffer_is_seen_by_a_spawned_process(tmp_path: Path) -> None:
    buffer = SampleBuffer.allocate(1, 10, ["signals"], shared=True)
    buffer.data["signals"][0, 3, 5] = 42.0
    buffer.count = 7
    buffer.consumed = 4
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_peek, args=(buffer.shared_parts(), q))
    p.start()
    assert q.get(timeout=30) == (42.0, 7, 4, 10)
    p.join(10)
    with pytest.raises(ValueError, match="shared memory"):
        SampleBuffer.allocate(1, 10, ["signals"]).shared_parts()


def _peek(parts: object, q: object) -> None:
    b = SampleBuffer.from_shared_parts(parts)  # type: ignore[arg-type]
    q.put((float(b.data["signals"][0, 3, 5]), b.count, b.consumed, b.capacity))  # type: ignore[attr-defined]


def test_rows_events_and_attributes_reach_the_files(tmp_path: Path) -> None:
    pw, buffer, paths = open_writer(tmp_path)
    buffer.end[1] = 2000  # trial 1 stops early (set before its rows past 2000 exist)
    fill(buffer, 0, 1500)
    pw.event(None, 0.5, 500, "tare", "upright tare done")
    deadline = time.monotonic() + 30  # the child flushes on its own clock meanwhile (a loaded machine: later)
    while pw.flushes < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert pw.flushes >= 2
    with h5py.File(paths[0], "r", locking=False) as f:  # readable while written (the writer locks it)
        assert f.attrs["status"] == "running" and f["signals/time"].shape[0] == 1500
    fill(buffer, 1500, 3000)
    pw.event(1, 1.9, 1900, "safety-stop", "force above its limit")
    pw.set_group_attrs(0, "tare", {"force_offset_n": 1.5})
    assert pw.error is None
    pw.finish([("complete", ""), ("aborted", "force above its limit")])
    t0, t1 = load_trial(paths[0]), load_trial(paths[1])
    assert t0.status == "complete" and t1.status == "aborted"
    assert t1.attrs["abort_reason"] == "force above its limit"
    assert t0.signals["time"].shape == (3000,) and t1.signals["time"].shape == (2000,)
    np.testing.assert_array_equal(t0.signals["time"], np.arange(3000) * 1e-3)
    np.testing.assert_array_equal(t0.signals["force"], np.arange(3000) + 5.0)
    assert [e.kind for e in t0.events] == ["tare"] and [e.kind for e in t1.events] == ["tare", "safety-stop"]
    assert t0.groups["tare"]["force_offset_n"] == 1.5


def test_a_killed_writer_is_reported_and_the_control_process_keeps_every_row(tmp_path: Path) -> None:
    pw, buffer, paths = open_writer(tmp_path)
    fill(buffer, 0, 1000)
    time.sleep(0.2)
    pw._proc.kill()
    pw._proc.join(10)
    fill(buffer, 1000, 2500)
    seen = [pw.error for _ in range(101)]  # the loop reads it once per tick
    assert seen[-1] is not None and "writer process ended" in seen[-1]
    pw.event(None, 2.5, 2500, "safety-stop", f"the trial file could not be written ({seen[-1]})")
    pw.finish([("aborted", "")] * 2)
    for p in paths:
        t = load_trial(p)
        assert t.status == "aborted" and "writer process" in t.attrs["abort_reason"]
        np.testing.assert_array_equal(t.signals["time"], np.arange(2500) * 1e-3)
        assert [e.kind for e in t.events] == ["safety-stop", "error"]


PARENT = textwrap.dedent(
    """
    import os, signal, sys
    from pathlib import Path
    import numpy as np
    from exo_cli.trial.writer import SampleBuffer, TrialWriter
    from exo_cli.trial.writer_process import ProcessWriter
    if __name__ == "__main__":
        out = Path(sys.argv[1])
        buffer = SampleBuffer.allocate(1, 10000, ["signals"], shared=True)
        attrs = {"software_version": "test", "created_utc": "2026-01-01T00:00:00Z", "plant": "rig",
                 "subject": "S1", "load_kg": 15.0, "control_mode": "closed-loop", "rate_hz": 1000.0,
                 "protocol_toml": "", "config_json": "{}", "seed": 0}
        w = TrialWriter(out / "t.h5", attrs, truth=False, timing=False)
        pw = ProcessWriter([w], buffer, interval_s=0.5)
        pw.start()
        for k in range(7777):
            buffer.data["signals"][0, k, 0] = k * 1e-3
            buffer.count = k + 1
        print(pw._proc.pid, flush=True)
        os.kill(os.getpid(), signal.SIGKILL)  # before the next flush is due
    """
)


def test_a_killed_control_process_leaves_an_aborted_file_with_every_row(tmp_path: Path) -> None:
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    proc = subprocess.run([sys.executable, str(script), str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    child = int(proc.stdout.split()[0])
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    t = load_trial(tmp_path / "t.h5")
    assert t.status == "aborted" and t.attrs["abort_reason"] == PARENT_DIED
    np.testing.assert_array_equal(t.signals["time"], np.arange(7777) * 1e-3)
    assert [e.kind for e in t.events] == ["error"] and t.events[0].tick == 7777


def test_a_session_stops_the_motor_when_its_writer_process_dies(tmp_path: Path) -> None:
    """The simulated plant with the rig's writer: kill the writer mid-trial; the loop stops the
    motor within the liveness check, and the files still hold every row, aborted."""
    proto = load_protocol(resource_path("protocols", "stoop-8s.toml"), overrides={"timing.cycles": 1})
    killed_at: list[int] = []

    def progress(k: int, cycle: int, phase: int) -> None:
        if k == 5000:
            child = next(p for p in mp.active_children() if p.name == "exo-trial-writer")
            child.kill()
            child.join(10)
            killed_at.append(k)

    opts = SessionOptions(out=tmp_path, writer="process")
    with pytest.raises(ExoError, match=r"writer process failed .*every recorded row was written"):
        run_session(proto, [proto.subject("S1")], opts, progress=progress)
    assert killed_at == [5000]
    (path,) = tmp_path.glob("*.h5")
    t = load_trial(path)
    assert t.status == "aborted" and "could not be written" in t.attrs["abort_reason"]
    stops = [e for e in t.events if e.kind == "write-failure"]
    assert len(stops) == 1 and 5000 < stops[0].tick <= 5000 + 101, t.events
    hold = int(np.ceil(proto.body.safety.stop_hold_s * 1000))
    assert t.n_samples == stops[0].tick + hold + 1
    mode = t.signals["drive_mode"]
    assert np.all(mode[stops[0].tick :] == 0) and np.any(mode[: stops[0].tick] != 0)  # mode 0 from the stop on
    assert json.loads(t.attrs["config_json"])["seed"] == 0


def test_a_slow_child_that_then_finishes_is_not_recovered(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The loop calls a child hung when it has not flushed for STALE_S (here made 0 s, as when
    a busy machine starves it, for instance with the loop pinned to the other CPU); the loop then
    stops the trial. If the child still answers ``finish``, it has written every row and closed
    the files: they are kept as it closed them, and finish() does not try to reopen them."""
    import exo_cli.trial.writer_process as wp

    pw, buffer, paths = open_writer(tmp_path, batch=1)
    fill(buffer, 0, 1200)
    monkeypatch.setattr(wp, "STALE_S", 0.0)
    while pw.error is None:  # every LIVENESS_EVERY checks; the child is alive but "stale"
        pass
    assert "has not flushed" in str(pw.error)
    pw.finish([("aborted", "the trial file could not be written (stale)")])  # must not raise
    trial = load_trial(paths[0])
    assert trial.status == "aborted" and trial.n_samples == 1200
