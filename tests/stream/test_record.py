"""Recording external LSL streams on the rig (the rig file's ``[[streams]]``, design/emg.md):
a trial against the rig emulator while a separate process publishes 8 EMG channels at 2000 Hz
on a clock offset by a known amount (a Linux time namespace, where the machine allows it)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import h5py
import numpy as np
import pytest

pylsl = pytest.importorskip("pylsl")
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "rig"))

from rig_harness import (  # noqa: E402
    E2E_TIMING,
    RELAXED_LIMITS,
    RELAXED_TRIAL_SAFETY,
    RELAXED_WATCHDOG_S,
    emulated_rig,
    write_protocol,
)

from exo_cli.errors import ConfigError  # noqa: E402
from exo_cli.protocol import load_protocol  # noqa: E402
from exo_cli.rig.session import open_rig_plant  # noqa: E402
from exo_cli.run.session import SessionOptions, run_session  # noqa: E402
from exo_cli.trial.streams import read_stream  # noqa: E402

RATE = 2000.0
MONTAGE = ["LT_L1_L", "LT_L1_R", "IL_L3_L", "IL_L3_R"]
TIMING = E2E_TIMING  #: one 2 s + 2 s cycle (a faster stoop trips the emulated rig's 250 N limit)
ATTEMPTS = 3
OFFSET_S = 1234  #: the amplifier's clock reads this much more than the machine's


def _time_namespaces() -> bool:
    if shutil.which("unshare") is None:
        return False
    r = subprocess.run(["unshare", "--time", "--monotonic", "10", "true"], capture_output=True)
    return r.returncode == 0


OFFSET = OFFSET_S if _time_namespaces() else 0.0


@contextmanager
def amplifier(name: str, *, labels: list[str] = MONTAGE) -> Iterator[tuple[float, subprocess.Popen[str]]]:
    """The publisher process (tests/stream/record_outlet.py); yields its t_start on its own
    clock, and the process."""
    cmd = [sys.executable, str(HERE / "record_outlet.py"), name, "--labels", ",".join(labels), "--seconds", "60"]
    if OFFSET:
        cmd = ["unshare", "--time", "--monotonic", str(OFFSET), *cmd]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        assert line.startswith("start "), f"the publisher did not start: {line!r}"
        yield float(line.split()[1]), proc
    finally:
        proc.kill()
        proc.wait(10)


def run(tmp_path: Path, name: str, rig_extra: str, kill_at_tick: int | None = None) -> tuple[Path, float]:
    """One trial on the emulated rig recording the streams of ``rig_extra``, with a fresh
    publisher of stream ``name`` (killed at tick ``kill_at_tick``, if given); the file and the
    publisher's t_start. A trial the emulated rig stops for its own reasons (this machine
    freezes for tens of milliseconds when loaded, and the drive's counter or timeout trips, as on
    a real rig) is run again, at most :data:`ATTEMPTS` times: these tests are about the streams."""
    proto_path = write_protocol(tmp_path / "short.toml", timing=TIMING, safety=RELAXED_TRIAL_SAFETY)
    proto = load_protocol(proto_path)
    subj = proto.subject("S1")
    reasons = []
    for attempt in range(ATTEMPTS):
        d = tmp_path / f"attempt{attempt}"
        d.mkdir()
        with (
            amplifier(name) as (t_start, proc),
            emulated_rig(
                d, proto, subj, limits=RELAXED_LIMITS, watchdog_s=RELAXED_WATCHDOG_S, rig_extra=rig_extra
            ) as rig,
        ):

            def kill(k: int, cycle: int, phase: int) -> None:  # the loop's progress, every 250 ticks
                if kill_at_tick is not None and k >= kill_at_tick and proc.poll() is None:
                    proc.kill()  # SIGKILL: no goodbye to the inlet

            plant = open_rig_plant(rig.rig_path, proto, subj)
            try:
                res = run_session(proto, [subj], SessionOptions(out=d / "out"), plant=plant, progress=kill)
            finally:
                plant.close()
        out = res.outcomes[0]
        if out.status == "complete":
            return out.path, t_start
        reasons.append(out.reason)
    raise AssertionError(f"no trial completed in {ATTEMPTS} attempts: {reasons}")


def truth(path: Path, t_start: float) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(index k, true trial time of k, trial start, end) of the recorded stream."""
    s = read_stream(path, "emg")
    k = s.data[:, 0].astype(np.int64)
    with h5py.File(path) as f:
        lsl_t0 = float(f["clock/lsl_time"][0] - f["clock/trial_time"][0])
        t = f["signals/time"][()]
    return k, t_start + k / RATE - OFFSET - lsl_t0, float(t[0]), float(t[-1])


def test_every_sample_recorded_on_trial_time(tmp_path: Path) -> None:
    name = f"emg-{uuid.uuid4().hex[:8]}"
    path, t_start = run(tmp_path, name, f'[[streams]]\nname = "{name}"\ntype = "EMG"\nrequired = true\n')
    s = read_stream(path, "emg")
    k, true_t, t0, t1 = truth(path, t_start)
    np.testing.assert_array_equal(np.diff(k), 1)  # no sample lost or repeated
    np.testing.assert_array_equal(s.time_lsl, t_start + k / RATE)  # stamps exactly as sent
    assert np.max(np.abs(s.time - true_t)) < 1e-3  # trial time within 1 ms of the truth
    inside = (s.time >= t0) & (s.time <= t1)
    expected = (t1 - t0) * RATE
    assert abs(inside.sum() - expected) <= max(2, 1e-3 * expected)
    assert s.time[-1] >= t1  # samples up to (and past) the trial's end are kept
    assert s.meta.channel_labels[1:5] == tuple(MONTAGE) and s.meta.channel_count == 8
    assert s.meta.muscles is not None and s.meta.sides is not None and s.meta.levels is not None
    assert s.meta.muscles[1:3] == ("longissimus thoracis", "longissimus thoracis")
    assert s.meta.sides[1:3] == ("left", "right") and s.meta.levels[3] == "L3" and s.meta.muscles[0] == ""
    assert s.gaps == 0 and abs(s.samples_expected - s.samples) <= 2
    assert s.clock_offsets.shape[0] >= 3 and np.all(np.diff(s.clock_offsets[:, 0]) <= 5.0)
    assert np.all(np.abs(s.clock_offsets[:, 1] + OFFSET) < 1e-3)  # the offset as measured
    with h5py.File(path) as f:
        assert f.attrs["status"] == "complete"
        assert f["streams/emg/data"].compression == "gzip"


def test_a_stream_killed_mid_trial_is_an_event_and_the_trial_completes(tmp_path: Path) -> None:
    name = f"emg-{uuid.uuid4().hex[:8]}"
    path, _ = run(tmp_path, name, f'[[streams]]\nname = "{name}"\nrequired = true\n', kill_at_tick=2000)
    with h5py.File(path) as f:
        assert f.attrs["status"] == "complete"
        kinds = [bytes(k).decode() for k in f["events"]["kind"]]
        msgs = [bytes(m).decode() for m in f["events"]["message"]]
    assert kinds.count("stream-lost") == 1, list(zip(kinds, msgs, strict=True))
    lost_at = float(f_events_time(path, "stream-lost"))
    assert 2.0 <= lost_at < 2.0 + 1.5  # found within the stall time (1 s) and a flush
    s = read_stream(path, "emg")
    assert 0 < s.samples < s.samples_expected  # what it sent before it died, and the loss shows
    np.testing.assert_array_equal(np.diff(s.data[:, 0].astype(np.int64)), 1)


@pytest.mark.shared_cores  # refused before the rig opens: no loop runs
def test_required_stream_absent_or_montage_label_missing_refuses_before_the_drive(tmp_path: Path) -> None:
    proto_path = write_protocol(tmp_path / "short.toml", timing=TIMING, safety=RELAXED_TRIAL_SAFETY)
    proto = load_protocol(proto_path)
    subj = proto.subject("S1")
    absent = f"emg-{uuid.uuid4().hex[:8]}"
    extra = f'[[streams]]\nname = "{absent}"\nrequired = true\n'
    with emulated_rig(tmp_path, proto, subj, limits=RELAXED_LIMITS, rig_extra=extra) as rig:
        with pytest.raises(ConfigError) as err:
            open_rig_plant(rig.rig_path, proto, subj)
        assert rig.listener.first_enable() is None and not rig.listener.frames  # the rig was never opened
    msg = str(err.value)
    assert "is required but no such LSL stream was found" in msg and "rig.toml" in msg and "\n" not in msg
    name = f"emg-{uuid.uuid4().hex[:8]}"
    d = tmp_path / "b"
    d.mkdir()
    with (
        amplifier(name, labels=MONTAGE[:3]),
        emulated_rig(d, proto, subj, rig_extra=f'[[streams]]\nname = "{name}"\n') as rig,
    ):
        with pytest.raises(ConfigError, match="montage names channel 'IL_L3_R'"):
            open_rig_plant(rig.rig_path, proto, subj)
        assert not rig.listener.frames


@pytest.mark.shared_cores  # the stream lookup alone: no rig, no loop
def test_an_optional_stream_absent_is_a_note(tmp_path: Path) -> None:
    from exo_cli.rig.config import StreamEntry
    from exo_cli.stream.record import resolve_streams

    notes: list[str] = []
    specs = resolve_streams(
        [StreamEntry(type=f"none-{uuid.uuid4().hex[:6]}")], source="rig.toml", timeout_s=0.3, notes=notes
    )
    assert specs == [] and "no such LSL stream found" in notes[0]


def f_events_time(path: Path, kind: str) -> float:
    with h5py.File(path) as f:
        ev = f["events"][()]
    return float(next(e[0] for e in ev if bytes(e[2]).decode() == kind))
