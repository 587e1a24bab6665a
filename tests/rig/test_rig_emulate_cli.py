"""``exo emulate-rig``: a user dry-runs a rig file against the emulator in another process, then
``exo run-trial --plant rig`` with the same rig file."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from rig_harness import BASE_PROTOCOL, E2E_TIMING, RELAXED_TRIAL_SAFETY, write_protocol
from typer.testing import CliRunner

from exo_cli.cli.main import app

EXO = (
    [str(Path(sys.executable).with_name("exo"))]
    if Path(sys.executable).with_name("exo").exists()
    else [sys.executable, "-m", "exo_cli"]
)


def test_list_faults() -> None:
    res = CliRunner().invoke(
        app, ["emulate-rig", "--rig", "x.toml", "-p", str(BASE_PROTOCOL), "-s", "S1", "--list-faults"]
    )
    assert res.exit_code == 0
    assert {"drive_silent", "imu_freeze", "force_spike", "ignore_commands"} <= set(res.output.split())


def test_a_virtual_bus_is_refused(tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text('[can]\ninterface = "virtual"\nchannel = "x"\n[imu]\nport = "/dev/null"\n')
    res = CliRunner().invoke(app, ["emulate-rig", "--rig", str(rig), "-p", str(BASE_PROTOCOL), "-s", "S1"])
    assert res.exit_code == 2 and "does not cross processes" in res.output


def multicast_works(group: str) -> bool:
    try:
        import can

        bus = can.Bus(interface="udp_multicast", channel=group)
        bus.shutdown()
        return True
    except Exception:
        return False


@pytest.mark.slow
@pytest.mark.shared_cores  # a trial across two processes completes: no deadline or timeout checked
@pytest.mark.parametrize("interface", ["udp_multicast", "exo_unix"])
def test_dry_run_in_two_processes(tmp_path: Path, stall_probe: Any, interface: str) -> None:
    if interface == "udp_multicast":
        channel = f"239.74.{os.getpid() % 250}.{(os.getpid() // 250) % 250 + 1}"
        if not multicast_works(channel):
            pytest.skip("python-can udp_multicast is not available here")
    else:  # exo_cli/rig/unixcan.py: the emulator takes one end, run-trial the other
        channel = f"dry-{os.getpid()}-{tmp_path.name}"
    link = tmp_path / "imu"
    rig = tmp_path / "rig.toml"
    rig.write_text(
        f'[can]\ninterface = "{interface}"\nchannel = "{channel}"\n\n[imu]\nport = "{link}"\n\n'
        "[limits]\nmax_force_n = 300.0\ndrive_timeout_s = 0.1\nimu_timeout_s = 0.2\n"
    )
    proto = write_protocol(tmp_path / "p.toml", timing=E2E_TIMING, safety=RELAXED_TRIAL_SAFETY)
    emu = subprocess.Popen(
        [
            *EXO,
            "emulate-rig",
            "--rig",
            str(rig),
            "-p",
            str(proto),
            "-s",
            "S1",
            "--imu-link",
            str(link),
            "--watchdog-ms",
            "200",
            "--duration",
            "60",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert emu.stdout is not None
        lines = [emu.stdout.readline() for _ in range(2)]
        assert "IMU on" in lines[0] and link.is_symlink(), lines
        notes = []
        for attempt in range(3):
            t0 = time.perf_counter()
            run = subprocess.run(
                [
                    *EXO,
                    "run-trial",
                    str(proto),
                    "--plant",
                    "rig",
                    "--rig",
                    str(rig),
                    "-s",
                    "S1",
                    "-q",
                    "-o",
                    str(tmp_path / f"out{attempt}"),
                ],
                capture_output=True,
                text=True,
                timeout=60,
            )
            stall = stall_probe.longest(t0, time.perf_counter())
            if run.returncode == 0:
                break
            notes.append(f"exit {run.returncode}: {run.stdout[-200:]} {run.stderr[-300:]} (stall {stall * 1e3:.0f} ms)")
            assert run.returncode == 3 and stall > 0.04, notes
        else:
            pytest.fail("; ".join(notes))
        assert "(complete," in run.stdout, run.stdout
        assert "cue: cycle 1/1: bend forward" in run.stderr
    finally:
        emu.terminate()
        out, _ = emu.communicate(timeout=10)
    assert "stopped:" in out and not link.exists()  # the emulator removed its symlink
