"""A stand-in for the ``nidaqmx`` package (no NI driver here): the calls DaqLoadCell makes,
with volts from a function the test sets, paced by the sample clock, and a switch that makes
every read time out (a device unplugged)."""

from __future__ import annotations

import sys
import time
import types
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np


class FakeDevice:
    volts: Callable[[], float] = staticmethod(lambda: 0.0)  # type: ignore[assignment]
    dead = False
    started: ClassVar[list[dict[str, Any]]] = []


class _Channels:
    def __init__(self, task: Task) -> None:
        self.task = task

    def add_ai_voltage_chan(self, physical_channel: str, min_val: float = -5.0, max_val: float = 5.0) -> None:
        self.task.config.update(channel=physical_channel, min_val=min_val, max_val=max_val)


class _Timing:
    def __init__(self, task: Task) -> None:
        self.task = task

    def cfg_samp_clk_timing(self, rate: float, sample_mode: Any = None, samps_per_chan: int = 1000) -> None:
        self.task.config.update(rate=rate, sample_mode=sample_mode)


class Task:
    def __init__(self) -> None:
        self.config: dict[str, Any] = {}
        self.ai_channels = _Channels(self)
        self.timing = _Timing(self)
        self.in_stream = self
        self.closed = False

    def start(self) -> None:
        FakeDevice.started.append(self.config)

    def stop(self) -> None:
        pass

    def close(self) -> None:
        self.closed = True


class AnalogSingleChannelReader:
    def __init__(self, stream: Task) -> None:
        self.task = stream

    def read_many_sample(self, data: np.ndarray, number_of_samples_per_channel: int = -1, timeout: float = 10.0) -> int:
        if FakeDevice.dead:
            time.sleep(timeout)
            raise RuntimeError("DaqReadError: the read timed out (fake)")
        time.sleep(number_of_samples_per_channel / self.task.config["rate"])
        data[:number_of_samples_per_channel] = FakeDevice.volts()
        return number_of_samples_per_channel


def install(monkeypatch: Any) -> type[FakeDevice]:
    """Put the fake into ``sys.modules`` for one test."""
    root = types.ModuleType("nidaqmx")
    root.Task = Task  # type: ignore[attr-defined]
    constants = types.ModuleType("nidaqmx.constants")
    constants.AcquisitionType = types.SimpleNamespace(CONTINUOUS="continuous")  # type: ignore[attr-defined]
    readers = types.ModuleType("nidaqmx.stream_readers")
    readers.AnalogSingleChannelReader = AnalogSingleChannelReader  # type: ignore[attr-defined]
    for name, mod in (("nidaqmx", root), ("nidaqmx.constants", constants), ("nidaqmx.stream_readers", readers)):
        monkeypatch.setitem(sys.modules, name, mod)
    FakeDevice.volts = staticmethod(lambda: 0.0)  # type: ignore[assignment]
    FakeDevice.dead = False
    FakeDevice.started = []
    return FakeDevice
