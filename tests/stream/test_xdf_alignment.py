"""An XDF recording put on a trial's time base (exo_cli.analysis.xdf_on_trial_time), from a
minimal XDF file written by the test (tests/stream/xdf_fixture.py) with known clock offsets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyxdf")

from xdf_fixture import XdfStream, write_xdf

from exo_cli.analysis import xdf_on_trial_time
from exo_cli.errors import ExoError, TrialFileError
from exo_cli.trial.schema import SIGNAL_NAMES
from exo_cli.trial.writer import TrialWriter, write_trial_file

LSL_T0 = 51234.5678  #: the trial machine's LSL clock at trial time 0
RATE = 1000.0
SOURCE = "exo-cli/stoop-8s/S1/2026-01-01T00:00:00.000Z"


def make_trial(path: Path, drift: float = 0.0) -> Path:
    """A 6 s trial whose /clock says: LSL = LSL_T0 + (1 + drift) trial time."""
    n = int(6 * RATE)
    t = np.arange(n) / RATE
    sig = {name: np.zeros(n) for name in SIGNAL_NAMES}
    sig["time"] = t
    sig["cycle"] = np.full(n, -1, dtype=np.int32)
    sig["phase"] = np.full(n, -1, dtype=np.int8)
    attrs = {"subject": "S1", "plant": "sim", "rate_hz": RATE}
    write_trial_file(path, attrs, sig, status="running")
    w = TrialWriter.reopen(path)
    for tt in np.arange(0.0, 6.01, 0.1):
        w.add_clock(float(tt), LSL_T0 + (1 + drift) * tt)
    w.set_group_attrs("clock", {"signals_source_id": SOURCE, "trial_time_is_wall_time": True})
    w.close("complete")
    return path


def emg(trial_times: np.ndarray, sender_minus_trial_lsl: float, recorder_offset: float, sid: int = 1) -> XdfStream:
    """An instrument whose samples happen at ``trial_times``; its value is that true trial time.
    Its clock reads ``sender_minus_trial_lsl`` more than the trial machine's LSL clock; the recorder's
    clock reads ``recorder_offset`` more than the sender's (what LabRecorder's ClockOffset says)."""
    stamps = LSL_T0 + trial_times + sender_minus_trial_lsl
    offs = [(float(LSL_T0 + k + sender_minus_trial_lsl + recorder_offset), recorder_offset) for k in range(0, 8)]
    return XdfStream(
        sid,
        "EMG-erector",
        "EMG",
        ["true_trial_time", "emg_uv"],
        2000.0,
        "double64",
        stamps,
        np.column_stack([trial_times, np.sin(trial_times)]),
        source_id="emg-amp-1",
        offsets=offs,
    )


def test_clock_table_aligns_a_stream_with_a_known_offset_within_1ms(tmp_path: Path) -> None:
    """LabRecorder on the trial's machine: the EMG host's clock runs 0.25 s behind; ClockOffset
    +0.25 s brings it onto this machine's LSL clock, and /clock onto trial time."""
    trial = make_trial(tmp_path / "t.h5")
    true_t = np.arange(-0.5, 6.5, 1 / 2000.0)
    marks_t = np.array([1.0, 2.5, 4.75])
    markers = XdfStream(
        2,
        "EMG-markers",
        "Markers",
        ["marker"],
        0.0,
        "string",
        LSL_T0 + marks_t - 0.25,
        [["on"], ["mvc"], ["off"]],
        offsets=[(LSL_T0 + k, 0.25) for k in range(3)],
    )
    xdf = write_xdf(tmp_path / "lab.xdf", [emg(true_t, -0.25, 0.25), markers])
    out = xdf_on_trial_time(xdf, trial)
    df = out["EMG-erector"]
    assert len(df) == true_t.size
    assert np.max(np.abs(df["time"].to_numpy() - df["true_trial_time"].to_numpy())) < 1e-3
    # an offset left uncorrected would be 0.25 s off: the check could fail
    assert np.max(np.abs(df["recorder_time"].to_numpy() - LSL_T0 - df["true_trial_time"].to_numpy())) < 1e-3
    assert "/clock" in df.attrs["alignment"]
    m = out["EMG-markers"]
    assert list(m["marker"]) == ["on", "mvc", "off"]
    np.testing.assert_allclose(m["time"], marks_t, atol=1e-3)


def test_clock_drift_is_followed(tmp_path: Path) -> None:
    """Trial clock and LSL clock drifting 100 ppm apart: the /clock pairs carry it (6 s: 0.6 ms)."""
    trial = make_trial(tmp_path / "t.h5", drift=1e-4)
    true_t = np.arange(0.0, 6.0, 1 / 2000.0)
    stamps_sender = LSL_T0 + (1 + 1e-4) * true_t
    s = emg(true_t, 0.0, 0.0)
    s.stamps = stamps_sender
    s.offsets = [(LSL_T0 + k, 0.0) for k in range(3)]
    df = xdf_on_trial_time(write_xdf(tmp_path / "lab.xdf", [s]), trial)["EMG-erector"]
    assert np.max(np.abs(df["time"].to_numpy() - true_t)) < 1e-5


def test_the_trials_own_stream_aligns_a_recording_made_elsewhere(tmp_path: Path) -> None:
    """LabRecorder on another machine (its clock 3.7 s ahead of the trial machine's): /clock alone
    would be 3.7 s off, the trial's own stream in the recording gives the map."""
    trial = make_trial(tmp_path / "t.h5")
    t = np.arange(0.0, 6.0, 1 / RATE)
    rows = np.zeros((t.size, len(SIGNAL_NAMES)))
    rows[:, 0] = t
    exo = XdfStream(
        3,
        "exo-stoop-8s-S1",
        "ExoTrial",
        list(SIGNAL_NAMES),
        RATE,
        "double64",
        LSL_T0 + t,
        rows,
        source_id=SOURCE,
        offsets=[(LSL_T0 + 3.7 + k, 3.7) for k in range(8)],
    )
    true_t = np.arange(0.2, 5.8, 1 / 2000.0)
    other = emg(true_t, 3.7, 0.0, sid=4)  # the EMG amplifier is on the recorder's clock
    out = xdf_on_trial_time(write_xdf(tmp_path / "lab.xdf", [exo, other]), trial)
    df = out["EMG-erector"]
    assert "own stream" in df.attrs["alignment"]
    assert np.max(np.abs(df["time"].to_numpy() - df["true_trial_time"].to_numpy())) < 1e-3
    np.testing.assert_allclose(out["exo-stoop-8s-S1"]["time"], t, atol=1e-6)


def test_bad_files_are_one_sentence(tmp_path: Path) -> None:
    trial = make_trial(tmp_path / "t.h5")
    bad = tmp_path / "bad.xdf"
    bad.write_bytes(b"XDF:\x01\x05\x02\x00garbage")
    with pytest.raises(ExoError, match=r"bad\.xdf"):
        xdf_on_trial_time(bad, trial)
    plain = tmp_path / "plain.h5"
    n = 10
    sig = {name: np.zeros(n) for name in SIGNAL_NAMES}
    write_trial_file(plain, {"subject": "S1"}, sig)
    with pytest.raises(TrialFileError, match="no /clock table"):
        xdf_on_trial_time(bad, plain)
