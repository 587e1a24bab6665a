"""The load cell read by an NI-DAQmx device instead of the drive (``[load_cell] source = "nidaqmx"``).

``design/rig-interface.md`` puts the load cell on the drive's ADC (``DriveSensors.cable_force``),
and that stays the default. Some rigs wire the amplifier to a National Instruments DAQ instead:
this reader samples one analog input continuously in the device's own clock, converts volts to
newtons with the rig file's calibration (``force = newton_per_volt * (volts - zero_v)``), and
keeps the latest value and its arrival time (``time.perf_counter``) for the control loop, in its
own thread like the IMU reader. The plant then takes the cable force from here and counts its
age with the drive's: a DAQ that stops delivering trips the drive timeout and stops the trial.

``nidaqmx`` is an optional extra (``pip install "exo-cli[daq]"``, plus NI's driver) and is
imported only when a rig file asks for this source.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from exo_cli.config import param
from exo_cli.errors import ConfigError, ExoError

INSTALL_HINT = 'pip install "exo-cli[daq]" and NI-DAQmx itself'


@dataclass(frozen=True)
class LoadCellConfig:
    """``[load_cell]`` (an addition the rig-interface contract allows: "more may be added")."""

    source: Literal["drive", "nidaqmx", "cia402", "can"] = param(
        "drive",
        "rig-interface.md: the drive reports the load cell in DriveSensors; nidaqmx: an NI DAQ reads it; "
        "cia402: an analogue input object of the CiA 402 drive; can: a frame of a separate amplifier in a DBC "
        "(design/drives.md)",
    )
    channel: str = param("", "nidaqmx only: the physical channel, e.g. Dev1/ai0")
    newton_per_volt: float = param(
        100.0, "nidaqmx only: the amplifier's calibration (N per V of output)", unit="N/V", gt=0, le=1e5
    )
    zero_v: float = param(0.0, "nidaqmx only: the amplifier's output at zero force", unit="V", ge=-10, le=10)
    max_v: float = param(10.0, "nidaqmx only: the input range, +- this", unit="V", gt=0, le=10)
    rate_hz: float = param(
        2000.0, "nidaqmx only: the device's sample clock; two samples per 1 kHz tick", unit="Hz", ge=1000, le=100_000
    )
    samples_per_read: int = param(
        2, "nidaqmx only: samples per read; the value handed to the loop is their mean", ge=1, le=100
    )
    object: str = param(
        "", 'cia402 only: the drive object of the analogue input, "0xINDEX:SUB" (EPOS4 analog input 1: "0x3160:1")'
    )
    newton_per_unit: float = param(
        1.0, "cia402 and can: force = newton_per_unit x (raw - zero) (design/drives.md)", unit="N", gt=0, le=1e6
    )
    zero: float = param(0.0, "cia402 and can: the raw value at zero force, in the object's own units")
    dbc: str = param("", "can only: the amplifier's DBC file, relative to the rig file")
    message: str = param("", "can only: the message in the DBC that carries the force")
    signal: str = param("", "can only: the signal of that message (its DBC scaling applied, then newton_per_unit)")
    lowpass_hz: float = param(
        0.0,
        "the amplifier's low-pass corner as its datasheet or setting states it (0: not stated); exo identify keeps "
        "it where the recording does not tell the filter (design/digital-twin.md)",
        unit="Hz",
        ge=0,
        le=1000,
    )
    noise_rms_n: float = param(
        0.0,
        "the amplifier's stated noise, N RMS before its filter (0: not stated); kept by exo identify as lowpass_hz is",
        unit="N",
        ge=0,
        le=100,
    )

    def __post_init__(self) -> None:
        if self.source == "nidaqmx" and not self.channel:
            raise ConfigError('load_cell.channel: needed when load_cell.source is "nidaqmx" (e.g. "Dev1/ai0").')
        if self.source == "cia402":
            from exo_cli.rig.drives.config import parse_object

            if not self.object:
                raise ConfigError('load_cell.object: needed when load_cell.source is "cia402" (e.g. "0x3160:1").')
            parse_object(self.object, "load_cell.object")
        if self.source == "can":
            for key in ("dbc", "message", "signal"):
                if not getattr(self, key):
                    raise ConfigError(f'load_cell.{key}: needed when load_cell.source is "can".')


def check_load_cell_dbc(cfg: LoadCellConfig, folder: Path, source: str) -> None:
    """``[load_cell] source = "can"``: the DBC exists and has the message and the signal."""
    from exo_cli.rig.drives.config import resolve

    path = resolve(cfg.dbc, folder)
    if not path.is_file():
        raise ConfigError(f"{source}: load_cell.dbc: the DBC file {path} does not exist.")
    import cantools

    try:
        db: Any = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except Exception as err:
        raise ConfigError(f"{source}: load_cell.dbc: {path} is not a readable DBC file ({err}).") from None
    try:
        msg = db.get_message_by_name(cfg.message)
    except KeyError:
        raise ConfigError(f'{source}: load_cell.message: "{cfg.message}" is not a message of {path}.') from None
    if cfg.signal not in [sig.name for sig in msg.signals]:
        raise ConfigError(f'{source}: load_cell.signal: "{cfg.signal}" is not a signal of {cfg.message} in {path}.')


def import_nidaqmx(source: str) -> Any:
    """Import ``nidaqmx`` now (not at start-up of the toolkit); one sentence if it is missing."""
    try:
        return importlib.import_module("nidaqmx")
    except ImportError:
        raise ExoError(
            f'{source}: load_cell.source is "nidaqmx" but the nidaqmx package is not installed ({INSTALL_HINT}).'
        ) from None


class DaqLoadCell:
    """Continuous acquisition of one analog input in a thread; :attr:`latest` is
    ``(perf_counter time, force in N)`` of the newest read, or None before the first."""

    def __init__(self, cfg: LoadCellConfig, *, source: str) -> None:
        self.cfg = cfg
        self.source = source
        self.latest: tuple[float, float] | None = None
        self.reads = 0
        self.errors = 0
        self.last_error = ""
        self._task: Any = None
        self._reader: Any = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rig-load-cell", daemon=True)

    def open(self) -> None:
        nidaqmx = import_nidaqmx(self.source)
        from nidaqmx.constants import AcquisitionType
        from nidaqmx.stream_readers import AnalogSingleChannelReader

        cfg = self.cfg
        try:
            task = nidaqmx.Task()
            task.ai_channels.add_ai_voltage_chan(cfg.channel, min_val=-cfg.max_v, max_val=cfg.max_v)
            task.timing.cfg_samp_clk_timing(
                cfg.rate_hz, sample_mode=AcquisitionType.CONTINUOUS, samps_per_chan=int(cfg.rate_hz)
            )
            self._reader = AnalogSingleChannelReader(task.in_stream)
            task.start()
        except Exception as err:
            with contextlib.suppress(Exception):
                task.close()
            raise ExoError(f"{self.source}: cannot start the load cell on {cfg.channel} ({err}).") from None
        self._task = task
        self._thread.start()

    def _run(self) -> None:
        cfg = self.cfg
        buf = np.zeros(cfg.samples_per_read)
        timeout_s = 0.1
        while not self._stop.is_set():
            try:
                self._reader.read_many_sample(buf, number_of_samples_per_channel=buf.size, timeout=timeout_s)
            except Exception as err:  # a read timed out or the device went away: the age grows
                self.errors += 1
                self.last_error = str(err)
                if self._stop.wait(0.01):
                    return
                continue
            volts = float(buf.mean())
            force = cfg.newton_per_volt * (volts - cfg.zero_v) if math.isfinite(volts) else math.nan
            self.latest = (time.perf_counter(), force)
            self.reads += 1

    def stats(self) -> dict[str, Any]:
        return {"reads": self.reads, "errors": self.errors, "last_error": self.last_error[:200]}

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)
        if self._task is not None:
            with contextlib.suppress(Exception):
                self._task.stop()
            with contextlib.suppress(Exception):
                self._task.close()
            self._task = None
