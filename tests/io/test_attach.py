"""``exo attach``: streams of an XDF file (written by tests/stream/xdf_fixture.py with known
clocks) copied into a trial file's /streams, aligned through the trial's markers and /clock."""

from __future__ import annotations

import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

pytest.importorskip("pyxdf")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "stream"))

from xdf_fixture import XdfStream, write_xdf

from exo_cli.cli.main import app
from exo_cli.errors import ExoError, TrialFileError
from exo_cli.io.attach import attach, changed_objects, digest
from exo_cli.trial.schema import SIGNAL_NAMES
from exo_cli.trial.streams import read_stream
from exo_cli.trial.writer import write_trial_file

LSL_T0 = 51234.5678  #: the trial machine's LSL clock at trial time 0
RATE = 1000.0
SOURCE = "exo-cli/stoop-8s/S1/2026-01-01T00:00:00.000Z"
MONTAGE = """
[[emg.channels]]
label = "LT_L1_L"
muscle = "longissimus thoracis"
side = "left"
level = "L1"
"""


def make_trial(path: Path, status: str = "complete") -> Path:
    """A 6 s trial whose /clock says LSL = LSL_T0 + trial time, streamed as SOURCE."""
    n = int(6 * RATE)
    sig = {name: np.zeros(n) for name in SIGNAL_NAMES}
    sig["time"] = np.arange(n) / RATE
    sig["cycle"] = np.full(n, -1, dtype=np.int32)
    sig["phase"] = np.full(n, -1, dtype=np.int8)
    attrs = {"subject": "S1", "plant": "sim", "rate_hz": RATE, "protocol_toml": MONTAGE}
    write_trial_file(path, attrs, sig, status=status)
    tt = np.arange(0.0, 6.01, 0.1)
    with h5py.File(path, "r+") as f:  # the /clock a streamed trial has (TrialWriter.add_clock's layout)
        g = f.create_group("clock")
        g["trial_time"] = tt
        g["lsl_time"] = LSL_T0 + tt
        g.attrs["signals_source_id"] = SOURCE
        g.attrs["trial_time_is_wall_time"] = True
    return path


def markers(recorder_minus_trial: float, sid: int = 2) -> XdfStream:
    """The trial's marker stream, stamped on the trial machine's LSL clock."""
    t = np.array([0.0, 1.0, 3.0, 5.0, 6.0])
    texts = [["trial-start: S1 stoop-8s"], ["cycle: 0"], ["phase: extension"], ["cycle: 1"], ["trial-end: complete"]]
    offs = [(LSL_T0 + k + recorder_minus_trial, recorder_minus_trial) for k in range(7)]
    return XdfStream(
        sid,
        "exo-stoop-8s-S1-markers",
        "Markers",
        ["marker"],
        0.0,
        "string",
        LSL_T0 + t,
        texts,
        SOURCE + "/markers",
        offs,
    )


def emg(true_t: np.ndarray, sender_minus_trial: float, recorder_minus_trial: float, sid: int = 1) -> XdfStream:
    """An amplifier whose clock reads ``sender_minus_trial`` more than the trial machine's LSL
    clock; its first channel is the true trial time, in microvolts (it must come back in V)."""
    stamps = LSL_T0 + true_t + sender_minus_trial
    off = recorder_minus_trial - sender_minus_trial
    offs = [(float(LSL_T0 + k + recorder_minus_trial), off) for k in range(-1, 8)]
    s = XdfStream(
        sid,
        "Trigno EMG",
        "EMG",
        ["LT_L1_L", "IL_L3_R"],
        2000.0,
        "double64",
        stamps,
        np.column_stack([true_t, np.sin(true_t)]) * 1e6,
        "trigno-1",
        offs,
    )
    return s


def _units_uv(s: XdfStream) -> XdfStream:
    s.header_xml = lambda: XdfStream.header_xml(s).replace("<unit>1</unit>", "<unit>uV</unit>")  # type: ignore[method-assign]
    return s


@pytest.mark.parametrize("recorder", [0.0, 3.7])  # LabRecorder on the trial's machine, or elsewhere
def test_attach_aligns_within_1ms_and_changes_nothing_else(tmp_path: Path, recorder: float) -> None:
    trial = make_trial(tmp_path / "t.h5")
    true_t = np.arange(-0.5, 6.5, 1 / 2000.0)
    amp = _units_uv(emg(true_t, -0.25, recorder))
    xdf = write_xdf(tmp_path / "lab.xdf", [amp, markers(recorder)])
    before = digest(trial)
    res = attach(trial, xdf)
    assert [a.group for a in res.attached] == ["Trigno EMG"]
    assert changed_objects_since(before, trial) == []
    s = read_stream(trial, "Trigno EMG")
    assert s.samples == true_t.size and s.data.dtype == np.float32
    np.testing.assert_array_equal(s.time_lsl, amp.stamps)  # as received
    assert np.max(np.abs(s.time - true_t)) < 1e-3
    # an uncorrected clock would be 0.25 s (or 3.7 s) off: the check can fail
    assert np.max(np.abs(s.time_lsl - LSL_T0 - true_t)) > 0.2
    np.testing.assert_allclose(s.data[:, 0], true_t.astype(np.float32), rtol=1e-6)  # uV -> V
    assert s.meta.channel_units == ("V", "V") and s.meta.type == "EMG" and s.meta.source_id == "trigno-1"
    assert s.meta.muscles == ("longissimus thoracis", "") and s.meta.sides == ("left", "")
    assert s.clock_offsets.shape == (9, 2) and s.gaps == 0 and s.samples_expected == true_t.size
    assert "<name>Trigno EMG</name>" in s.meta.info_xml
    with h5py.File(trial) as f:
        assert f["streams/Trigno EMG/data"].compression == "gzip"
        assert f.attrs["status"] == "complete"


def changed_objects_since(before: dict[str, str], path: Path) -> list[str]:
    after = digest(path)
    return sorted(k for k in before if after.get(k) != before[k])


def test_second_attach_and_bad_recordings_refused_leaving_the_file_as_it_was(tmp_path: Path) -> None:
    trial = make_trial(tmp_path / "t.h5")
    true_t = np.arange(0.0, 6.0, 1 / 2000.0)
    text = XdfStream(5, "notes", "Markers", ["text"], 0.0, "string", LSL_T0 + np.array([1.0]), [["hi"]], "pad")
    xdf = write_xdf(tmp_path / "lab.xdf", [emg(true_t, 0.0, 0.0), markers(0.0), text])
    res = attach(trial, xdf)
    assert res.skipped == ("notes: string samples, not numbers",)
    raw = trial.read_bytes()
    with pytest.raises(ExoError, match="exists already"):
        attach(trial, xdf)
    with pytest.raises(ExoError, match="'notes' holds string samples, not numbers"):
        attach(trial, xdf, ["notes"])
    with pytest.raises(ExoError, match="no markers of this trial"):
        attach(trial, write_xdf(tmp_path / "alone.xdf", [emg(true_t, 0.0, 0.0, sid=7)]))
    with pytest.raises(ExoError, match="no stream named 'EEG'"):
        attach(trial, xdf, ["EEG"])
    bad = tmp_path / "bad.xdf"
    bad.write_bytes(b"XDF:\x01\x05\x02\x00garbage")
    with pytest.raises(ExoError, match="not a readable XDF"):
        attach(trial, bad)
    assert trial.read_bytes() == raw  # every refusal left the file as it was, byte for byte
    assert not list(tmp_path.glob(".*.part"))


def test_markers_of_another_trial_and_a_running_file_refused(tmp_path: Path) -> None:
    trial = make_trial(tmp_path / "t.h5")
    m = markers(0.0)
    m.stamps = m.stamps + 0.5  # the start marker half a second off the trial's /clock
    with pytest.raises(ExoError, match="do not belong together"):
        attach(trial, write_xdf(tmp_path / "x.xdf", [emg(np.arange(0, 1, 5e-4), 0.0, 0.0), m]))
    running = make_trial(tmp_path / "r.h5", status="running")
    with pytest.raises(TrialFileError, match="still being written"):
        attach(running, tmp_path / "x.xdf")


def test_cli_one_sentence_and_exit_status(tmp_path: Path) -> None:
    trial = make_trial(tmp_path / "t.h5")
    true_t = np.arange(0.0, 6.0, 1 / 2000.0)
    runner = CliRunner()
    alone = write_xdf(tmp_path / "alone.xdf", [emg(true_t, 0.0, 0.0)])
    r = runner.invoke(app, ["attach", str(trial), str(alone)])
    assert r.exit_code == 2 and "no markers of this trial" in r.output and "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1
    xdf = write_xdf(tmp_path / "lab.xdf", [emg(true_t, 0.0, 0.0), markers(0.0)])
    r = runner.invoke(app, ["attach", str(trial), str(xdf), "--stream", "Trigno EMG"])
    assert r.exit_code == 0, r.output
    assert "attached /streams/Trigno EMG: 12000 samples x 2 channels at 2000 Hz" in r.output
    r = runner.invoke(app, ["attach", str(trial), str(xdf)])
    assert r.exit_code == 2 and "exists already" in r.output


def test_changed_objects_sees_a_changed_sample(tmp_path: Path) -> None:
    a = make_trial(tmp_path / "a.h5")
    b = tmp_path / "b.h5"
    b.write_bytes(a.read_bytes())
    with h5py.File(b, "r+") as f:
        f["signals/force"][10] = 1.0
    assert changed_objects(a, b, []) == ["signals/force"]
