"""``exo attach`` round trip: a real-time simulated trial streams its LSL outlets while a
separate outlet publishes EMG at 2000 Hz; a LabRecorder-like recorder (inlets, time_correction
every 0.5 s, XDF written by tests/stream/xdf_fixture.py) records all three; attached, every EMG
sample lands within 1 ms of its true trial time, as the existing XDF alignment puts it."""

from __future__ import annotations

import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

pylsl = pytest.importorskip("pylsl")
pytest.importorskip("pyxdf")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "stream"))

from xdf_fixture import XdfStream, write_xdf  # noqa: E402

from exo_cli.analysis.xdf import xdf_on_trial_time  # noqa: E402
from exo_cli.io.attach import attach, digest  # noqa: E402
from exo_cli.protocol import load_protocol  # noqa: E402
from exo_cli.run.session import SessionOptions, run_session  # noqa: E402
from exo_cli.trial.streams import read_stream  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
EMG_RATE = 2000.0
#: the recorder's clock reads this much more than this machine's (LabRecorder elsewhere)
RECORDER_AHEAD_S = 2.5


class EmgOutlet:
    """An amplifier: channel 0 is the sample's index, stamped t_start + k / rate (LSL clock)."""

    def __init__(self, name: str) -> None:
        info = pylsl.StreamInfo(name, "EMG", 2, EMG_RATE, pylsl.cf_float32, name + "-src")
        chans = info.desc().append_child("channels")
        for label in ("index", "LT_L1_L"):
            c = chans.append_child("channel")
            c.append_child_value("label", label)
            c.append_child_value("unit", "V")
        self.outlet = pylsl.StreamOutlet(info, chunk_size=0, max_buffered=60)
        self.stop = threading.Event()
        self.t_start = 0.0
        self.sent = 0
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        self.t_start = pylsl.local_clock()
        while not self.stop.is_set():
            due = int((pylsl.local_clock() - self.t_start) * EMG_RATE)
            if due > self.sent:
                k = np.arange(self.sent, due)
                data = np.column_stack([k, np.sin(k / 40.0) * 1e-4]).astype(np.float32)
                self.outlet.push_chunk(data, (self.t_start + k / EMG_RATE).tolist())
                self.sent = due
            time.sleep(0.005)


class Recorder:
    """LabRecorder's part that matters here: every sample as received, ClockOffsets."""

    def __init__(self, infos: list[Any]) -> None:
        self.inlets = [pylsl.StreamInlet(i, max_buflen=60, recover=False) for i in infos]
        for inlet in self.inlets:
            inlet.open_stream(timeout=10)
        self.infos = [inlet.info(timeout=5) for inlet in self.inlets]
        self.samples: list[list[Any]] = [[] for _ in infos]
        self.stamps: list[list[float]] = [[] for _ in infos]
        self.offsets: list[list[tuple[float, float]]] = [[] for _ in infos]
        self.done = threading.Event()
        self.threads = [threading.Thread(target=self._pull, args=(i,), daemon=True) for i in range(len(infos))]
        for th in self.threads:
            th.start()

    def _pull(self, i: int) -> None:
        inlet, idle, last_offset = self.inlets[i], 0, 0.0
        while idle < 20:
            if time.monotonic() - last_offset > 0.5:
                last_offset = time.monotonic()
                try:
                    off = inlet.time_correction(timeout=2.0)
                    self.offsets[i].append((pylsl.local_clock() + RECORDER_AHEAD_S, off + RECORDER_AHEAD_S))
                except (pylsl.util.LostError, pylsl.util.TimeoutError):
                    pass
            try:
                s, ts = inlet.pull_chunk(timeout=0.0, max_samples=100_000)
            except pylsl.util.LostError:
                break
            if ts:
                self.samples[i].extend(s)
                self.stamps[i].extend(ts)
                idle = 0
            else:
                time.sleep(0.02)
                idle += self.done.is_set()

    def write(self, path: Path) -> Path:
        self.done.set()
        for th in self.threads:
            th.join(30)
        streams = []
        for i, info in enumerate(self.infos):
            n = info.channel_count()
            labels, ch = [], info.desc().child("channels").child("channel")
            while not ch.empty():
                labels.append(ch.child_value("label"))
                ch = ch.next_sibling()
            text = info.channel_format() == pylsl.cf_string
            streams.append(
                XdfStream(
                    i + 1,
                    info.name(),
                    info.type(),
                    labels if len(labels) == n else [f"ch{j}" for j in range(n)],
                    info.nominal_srate(),
                    "string" if text else "double64",
                    np.asarray(self.stamps[i]),
                    self.samples[i] if text else np.asarray(self.samples[i], dtype=np.float64),
                    source_id=info.source_id(),
                    offsets=self.offsets[i],
                )
            )
        return write_xdf(path, streams)


def test_recorded_trial_and_emg_attach_within_1ms(tmp_path: Path) -> None:
    name = f"attachrt-{uuid.uuid4().hex[:8]}"
    overrides = {
        "name": name,
        "timing.cycles": 1,
        "timing.flexion_s": 1.0,
        "timing.extension_s": 1.0,
        "timing.lead_in_s": 1.0,
        "timing.lead_out_s": 0.5,
        "timing.ramp_s": 0.3,
    }
    proto = load_protocol(ROOT / "protocols" / "stoop-8s.toml", overrides=overrides)
    amp = EmgOutlet(f"{name}-emg")
    amp.thread.start()
    box: dict[str, Any] = {}
    opts = SessionOptions(out=tmp_path, stream=True, record_clock=True, realtime=True, stream_wait_s=20.0)

    def run() -> None:
        try:
            box["r"] = run_session(proto, [proto.subject("S1")], opts)
        except BaseException as err:  # pragma: no cover - reported below
            box["err"] = err

    th = threading.Thread(target=run)
    th.start()
    found = [
        pylsl.resolve_byprop("name", n, timeout=20) for n in (f"exo-{name}-S1", f"exo-{name}-S1-markers", f"{name}-emg")
    ]
    assert all(found), "a stream was not found on this machine"
    rec = Recorder([f[0] for f in found])
    th.join()
    time.sleep(0.3)
    amp.stop.set()
    amp.thread.join()
    if "err" in box:
        raise box["err"]
    trial = box["r"].outcomes[0].path
    xdf = rec.write(tmp_path / "lab.xdf")
    before = digest(trial)
    res = attach(trial, xdf)
    assert [a.group for a in res.attached] == [f"{name}-emg"]
    after = digest(trial)
    assert all(after.get(k) == v for k, v in before.items())  # nothing else changed
    s = read_stream(trial, f"{name}-emg")
    k = s.data[:, 0].astype(np.int64)
    np.testing.assert_array_equal(np.diff(k), 1)  # every sample the recorder got, in order
    assert s.samples == len(rec.stamps[2]) > 4000
    np.testing.assert_array_equal(s.time_lsl, amp.t_start + k / EMG_RATE)
    with h5py.File(trial) as f:
        lsl_t0 = float(f["clock/lsl_time"][0] - f["clock/trial_time"][0])
    truth = amp.t_start + k / EMG_RATE - lsl_t0  # the sample's time on the trial's clock
    assert np.max(np.abs(s.time - truth)) < 1e-3
    # the recorder's 2.5 s lead was taken out (by the markers): the check could fail
    assert np.max(np.abs(s.time - (truth + RECORDER_AHEAD_S))) > 2.0
    # the same alignment as the existing XDF reader (through the trial's own stream)
    df = xdf_on_trial_time(xdf, trial)[f"{name}-emg"]
    assert np.max(np.abs(df["time"].to_numpy() - s.time)) < 1e-3
