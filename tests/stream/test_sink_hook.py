"""The sink hook of BackgroundWriter: what a sink (the LSL outlet) is given, and that a failing
sink never stops the file."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import h5py
import numpy as np

from exo_cli.trial.schema import SIGNAL_NAMES
from exo_cli.trial.writer import BackgroundWriter, SampleBuffer, TrialWriter


class Recorder:
    def __init__(self) -> None:
        self.got: list[tuple[int, np.ndarray, list[tuple[float, int, str, str]]]] = []
        self.flushes = 0
        self.closed: list[tuple[str, str]] | None = None

    def rows(self, b: int, signals: Mapping[str, np.ndarray], events: Sequence[tuple[float, int, str, str]]) -> None:
        self.got.append((b, np.asarray(signals.get("time", np.empty(0))).copy(), list(events)))

    def flushed(self) -> None:
        self.flushes += 1

    def close(self, statuses: Sequence[tuple[str, str]]) -> None:
        self.closed = list(statuses)


class Broken(Recorder):
    def rows(self, b: int, signals: Mapping[str, np.ndarray], events: Sequence[tuple[float, int, str, str]]) -> None:
        raise RuntimeError("the network went away")


def test_sinks_get_each_files_new_rows_and_events_and_a_failing_one_is_dropped(tmp_path: Path) -> None:
    buf = SampleBuffer.allocate(2, 100, ["signals"])
    writers = [TrialWriter(tmp_path / f"t{b}.h5", {"subject": f"S{b}"}, truth=False, timing=False) for b in range(2)]
    rec, broken = Recorder(), Broken()
    pairs = iter([(0.0, 500.0), (0.02, 500.02), (0.05, 500.05)])
    bg = BackgroundWriter(writers, buf, sinks=[rec, broken], clock_pair=lambda: next(pairs, None))
    sig = buf.data["signals"]
    sig[:, :, SIGNAL_NAMES.index("time")] = np.arange(100) / 1000.0
    for stop in (20, 50):
        buf.count = stop
        if stop == 20:
            bg.event(1, 0.01, 10, "tare", "upright tare done")
        bg._drain()
    buf.end[:] = 50
    bg.finish([("complete", ""), ("aborted", "a stop")])
    # trial 0: rows 0-19 then 20-49; trial 1 the same, with its tare event in the first drain; the
    # broken sink's note reaches every file (and the working sink) with the next drain
    got = [(b, t[0], t.size, [e[2] for e in ev]) for b, t, ev in rec.got]
    assert got[:4] == [(0, 0.0, 20, []), (1, 0.0, 20, ["tare"]), (0, 0.02, 30, ["stream"]), (1, 0.02, 30, ["stream"])]
    assert rec.flushes == 3 and rec.closed == [("complete", ""), ("aborted", "a stop")]
    assert broken not in bg.sinks and bg.sink_errors == ["Broken stopped: the network went away"]
    for b in range(2):
        with h5py.File(tmp_path / f"t{b}.h5", "r") as f:
            assert f["signals/time"].shape == (50,)  # the file went on
            kinds = [bytes(k).decode() for k in f["events"]["kind"]]
            assert "stream" in kinds  # and says the stream stopped
            np.testing.assert_array_equal(f["clock/trial_time"][()], [0.0, 0.02, 0.05])
            np.testing.assert_array_equal(f["clock/lsl_time"][()], [500.0, 500.02, 500.05])
