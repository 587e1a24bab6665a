"""The load cell on an NI-DAQmx device ([load_cell] source = "nidaqmx"), with a stand-in for the
nidaqmx package (tests/rig/fake_nidaqmx.py): calibration, the optional import, the rig file's
checks, and a DAQ that stops delivering ends the trial like a silent drive."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from fake_nidaqmx import install
from rig_harness import (
    FAULT_TIMING,
    MARGIN_S,
    RELAXED_LIMITS,
    RELAXED_SAFETY,
    RELAXED_WATCHDOG_S,
    TICK_S,
    emulated_rig,
    machine_stall_s,
    run_on_emulated_rig,
    write_protocol,
)

from exo_cli.errors import ConfigError, ExoError
from exo_cli.protocol import load_protocol
from exo_cli.rig.config import load_rig_file
from exo_cli.rig.daq import DaqLoadCell, LoadCellConfig
from exo_cli.trial.reader import load_trial

DRIVE_TIMEOUT_S = 0.010  # rig-interface.md
#: one read of the DAQ: 2 samples at 2 kHz. The newest sample before the DAQ went silent is up
#: to two reads old: the stand-in paces its reads with time.sleep, which oversleeps up to a read
DAQ_READ_S = 0.001
DAQ_SECTION = '\n[load_cell]\nsource = "nidaqmx"\nchannel = "Dev1/ai0"\nnewton_per_volt = 100.0\nzero_v = 0.5\n'


def test_nidaqmx_is_imported_only_when_a_rig_file_asks_for_it() -> None:
    code = "import sys, exo_cli.cli.main, exo_cli.rig.plant, exo_cli.rig.session; print('nidaqmx' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_rig_file_checks_the_load_cell_section(tmp_path: Path) -> None:
    base = '[can]\ninterface = "virtual"\nchannel = "x"\n\n[imu]\nport = "/dev/null"\n'
    rig = tmp_path / "rig.toml"
    rig.write_text(base + '\n[load_cell]\nsource = "nidaqmx"\n')
    with pytest.raises(ConfigError, match=r"rig.toml: load_cell.channel: needed when load_cell.source"):
        load_rig_file(rig)
    rig.write_text(base + '\n[load_cell]\nsource = "adc"\n')
    with pytest.raises(ConfigError, match=r"rig.toml.*load_cell.source"):
        load_rig_file(rig)
    rig.write_text(base + DAQ_SECTION)
    cfg = load_rig_file(rig).config.load_cell
    assert cfg.source == "nidaqmx" and cfg.channel == "Dev1/ai0" and cfg.zero_v == 0.5
    rig.write_text(base)
    assert load_rig_file(rig).config.load_cell.source == "drive"  # the contract's default


def test_a_missing_nidaqmx_package_is_one_sentence(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # import fails as if not installed
    daq = DaqLoadCell(LoadCellConfig(source="nidaqmx", channel="Dev1/ai0"), source="rig.toml")
    with pytest.raises(ExoError, match=r"^rig.toml: .*nidaqmx package is not installed \(pip install"):
        daq.open()


def test_volts_become_newtons_with_the_calibration(monkeypatch: pytest.MonkeyPatch) -> None:
    dev = install(monkeypatch)
    dev.volts = staticmethod(lambda: 2.5)  # type: ignore[assignment]
    cfg = LoadCellConfig(source="nidaqmx", channel="Dev2/ai3", newton_per_volt=80.0, zero_v=0.5, max_v=5.0)
    daq = DaqLoadCell(cfg, source="rig.toml")
    daq.open()
    try:
        t0 = time.perf_counter()
        while daq.latest is None and time.perf_counter() - t0 < 2.0:
            time.sleep(0.001)
        assert daq.latest is not None and daq.latest[1] == pytest.approx(160.0)  # 80 N/V x (2.5 - 0.5) V
        assert dev.started == [
            {"channel": "Dev2/ai3", "min_val": -5.0, "max_val": 5.0, "rate": 2000.0, "sample_mode": "continuous"}
        ]
        dev.dead = True
        time.sleep(0.25)
        assert daq.stats()["errors"] >= 1 and "timed out" in daq.stats()["last_error"]
        assert time.perf_counter() - daq.latest[0] > 0.2  # the age grows: the plant sees it
    finally:
        daq.close()
    assert daq._thread.is_alive() is False


def test_a_daq_that_stops_delivering_stops_the_trial(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, stall_probe: Any
) -> None:
    """The cable force from the DAQ (the emulated load cell's value, in volts); the DAQ goes
    silent 50 ms after the drive is enabled; mode 0 within the drive timeout + a tick + two
    DAQ reads + the scheduling margin, net of machine stalls."""
    dev = install(monkeypatch)
    tested = {"drive_timeout_s": DRIVE_TIMEOUT_S}
    notes: list[str] = []
    for attempt in range(1, 4):  # an attempt that stopped before the DAQ went silent is repeated
        d = tmp_path / f"attempt{attempt}"
        d.mkdir()
        run = daq_silent_run(d, dev, tested, stall_probe)
        if run is not None:
            break
        notes.append(f"attempt {attempt}: stopped for another reason before the DAQ went silent")
    else:
        pytest.fail("; ".join(notes))
    o, plant, latency, net, span, count = run
    assert o.status == "aborted" and o.reason.startswith("no DriveStatus for"), o.reason
    bound = DRIVE_TIMEOUT_S + TICK_S + 2 * DAQ_READ_S + MARGIN_S
    print(f"LATENCY daq_silent: {latency * 1e3:.2f} ms, net {net * 1e3:.2f} ms, bound {bound * 1e3:.1f} ms {notes}")
    assert net <= bound
    assert span >= 0.1 and count >= 90  # mode 0 kept up for 100 ms
    trial = load_trial(o.path)
    assert trial.status == "aborted" and any(e.message.startswith("no DriveStatus") for e in trial.events)
    assert plant.stats()["load_cell"]["reads"] > 100
    assert '"source": "nidaqmx"' in trial.attrs["config_json"]  # the file names the load cell's source


def daq_silent_run(d: Path, dev: Any, tested: dict[str, float], probe: Any) -> tuple[Any, ...] | None:
    """One trial whose DAQ goes silent 50 ms after the drive is enabled; None if the trial had
    stopped before that (a machine freeze trips the plausibility checks of a short trial)."""
    proto_path = write_protocol(d / "protocol.toml", timing=FAULT_TIMING, safety={**RELAXED_SAFETY, **tested})
    proto = load_protocol(proto_path)
    with emulated_rig(
        d, proto, proto.subject("S1"), limits={**RELAXED_LIMITS, **tested}, watchdog_s=RELAXED_WATCHDOG_S
    ) as rig:
        emu = rig.emulator
        dev.dead = False
        dev.volts = staticmethod(lambda: 0.5 + emu._snapshot()[2] / 100.0)
        with rig.rig_path.open("a", encoding="utf-8") as f:
            f.write(DAQ_SECTION)
        killed: list[float] = []
        done = threading.Event()

        def kill_after_enable() -> None:
            while rig.listener.first_enable() is None and not done.wait(0.001):
                pass
            if not done.wait(0.05):
                dev.dead = True
                killed.append(time.perf_counter())

        threading.Thread(target=kill_after_enable, daemon=True).start()
        try:
            result, plant = run_on_emulated_rig(rig, proto_path, "S1", d / "out")
        finally:
            done.set()
        o = result.outcomes[0]
        stop = rig.listener.first_mode0_frame_after(killed[0]) if killed else None
        if stop is None or not o.reason.startswith("no DriveStatus for"):
            print(f"daq attempt stopped: {o.reason}")
            return None  # with every other limit relaxed, only a machine freeze stops it otherwise
        span, count = rig.listener.hold_after(stop.t, plant)
    latency = stop.t - killed[0]
    net = latency - machine_stall_s(probe, killed[0] - 0.001, stop.t)
    return o, plant, latency, net, span, count
