"""Every stop of an ODrive rig (design/drives.md), timed as test_cia402_faults times the CiA 402
ones: the stop is the first Set_Axis_State idle the host sends after the injection, then held
(Set_Axis_State idle with a zero input) for at least 100 ms; the reason in the file. Bounds: the
drive timeout for silent encoder estimates or load cell, the heartbeat timeout for a missing
Heartbeat (rig-interface.md's 10 ms; the Heartbeat timeout 20 ms with a Heartbeat every 2 ms), two ticks for
an axis error (it arrives in the next Heartbeat: one heartbeat period more) and a force spike.
Also: kill -9 of the host in another process (exo_unix) and the emulated ODrive's watchdog idles
the axis within its timeout."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import pytest
from drive_harness import AMPLIFIER_ID, ODRIVE_CYCLIC, ODRIVE_HEARTBEAT, ODRIVE_NODE, emulated_drive, odrive_rig_extra
from rig_harness import (
    FAULT_TIMING,
    MARGIN_S,
    RELAXED_LIMITS,
    RELAXED_SAFETY,
    TICK_S,
    machine_stall_s,
    run_on_emulated_rig,
    write_protocol,
)

from exo_cli.protocol import load_protocol
from exo_cli.rig.drives import odrive
from exo_cli.trial.reader import load_trial

pytestmark = pytest.mark.slow
ATTEMPTS = 8
AFTER_ENABLE_S = 0.05
HB_PERIOD_S = 0.005
DRIVE_TIMEOUT_S = 0.010
CASES: list[tuple[str, dict[str, Any], dict[str, Any], float, float, str]] = [
    ("drive_silent", {}, {"drive_timeout_s": DRIVE_TIMEOUT_S}, 0.2, DRIVE_TIMEOUT_S + TICK_S, "no DriveStatus for"),
    ("sensors_silent", {}, {"drive_timeout_s": DRIVE_TIMEOUT_S}, 0.2, DRIVE_TIMEOUT_S + TICK_S, "no DriveStatus for"),
    ("axis_error", {"bits": 0x1000}, {}, 0.2, HB_PERIOD_S + 2 * TICK_S, "CURRENT_LIMIT_VIOLATION"),
    # the Heartbeat every 2 ms, lost after 20 ms here: this loaded VM stalls the emulator for 10 ms
    ("heartbeat_stop", {}, {}, 0.020, 0.020 + TICK_S, "ODrive Heartbeat missing"),
    ("force_spike", {"spike_n": 1000.0, "duration_s": 0.02}, {}, 0.2, 2 * TICK_S, "above the hard limit"),
]


@pytest.mark.parametrize(
    ("fault", "options", "tested", "hb_timeout", "bound_s", "reason"), CASES, ids=[c[0] for c in CASES]
)
def test_odrive_fault_stops(
    tmp_path: Path,
    stall_probe: Any,
    fault: str,
    options: dict[str, Any],
    tested: dict[str, Any],
    hb_timeout: float,
    bound_s: float,
    reason: str,
) -> None:
    safety = {**RELAXED_SAFETY, **tested}
    limits = {**RELAXED_LIMITS, **{k: v for k, v in tested.items() if k in RELAXED_LIMITS}}
    notes = []
    for attempt in range(1, ATTEMPTS + 1):
        d = tmp_path / f"attempt{attempt}"
        d.mkdir()
        proto_path = write_protocol(d / "protocol.toml", timing=FAULT_TIMING, safety=safety)
        proto = load_protocol(proto_path)
        extra = odrive_rig_extra(heartbeat_timeout_s=hb_timeout)
        with emulated_drive(
            d,
            proto,
            proto.subject("S1"),
            "odrive-cansimple",
            limits=limits,
            rig_extra=extra,
            emulator={"heartbeat_ms": (0.002 if fault == "heartbeat_stop" else HB_PERIOD_S) * 1e3},
        ) as rig:
            emu = rig.emulator
            emu.inject_after_enable(fault, AFTER_ENABLE_S, **options)
            result, _ = run_on_emulated_rig(rig, proto_path, "S1", d / "out")
            frames = list(rig.listener.frames)
            t_inj = emu.stats.injected.get(fault)
            t_enable = emu.enables[-1] if emu.enables else None
            listener = rig.listener
        o = result.outcomes[0]
        stops = [f for f in frames if t_enable is not None and f.t > t_enable and f.word == odrive.IDLE]
        if t_inj is None or not stops or stops[0].t < t_inj or reason not in o.reason:
            notes.append(f"attempt {attempt}: {o.status} {o.reason!r} (stopped before the injection)")
            continue
        latency = stops[0].t - t_inj
        stall = machine_stall_s(stall_probe, t_inj - 0.001, stops[0].t)
        if latency - stall > bound_s + MARGIN_S and stall_probe.longest(t_inj - 0.001, stops[0].t) > MARGIN_S:
            notes.append(f"attempt {attempt}: {latency * 1e3:.1f} ms with a CPU stall inside")
            continue
        # the last good frame of what went silent, as the listener received it
        ids = {"drive_silent": ODRIVE_CYCLIC, "sensors_silent": {AMPLIFIER_ID}, "heartbeat_stop": {ODRIVE_HEARTBEAT}}
        last = listener.last_before(ids[fault], t_inj + 1e-4) if fault in ids else None
        good = stops[0].t - (last if last is not None else t_inj)
        print(
            f"LATENCY odrive {fault}: {latency * 1e3:.2f} ms from the injection to Set_Axis_State idle "
            f"(net {(latency - stall) * 1e3:.2f} ms, from the last good frame {good * 1e3:.2f} ms; "
            f"bound {bound_s * 1e3:.1f} + {MARGIN_S * 1e3:.1f} ms; "
            f"attempt {attempt})"
        )
        assert o.status == "aborted" and reason in o.reason
        assert latency - stall <= bound_s + MARGIN_S
        assert stops[-1].t - stops[0].t >= 0.099 and len(stops) >= 90
        trial = load_trial(o.path)
        assert trial.status == "aborted" and reason in str(trial.attrs["abort_reason"])
        return
    pytest.fail(f"{fault}: every attempt was disturbed: " + "; ".join(notes))


def test_the_odrive_idles_itself_when_the_host_is_killed(tmp_path: Path, stall_probe: Any) -> None:
    import can

    from exo_cli.rig.emulators.odrive import OdriveEmulator

    watchdog_s = 0.1
    proto_path = write_protocol(tmp_path / "p.toml", timing={**FAULT_TIMING, "cycles": 3}, safety=RELAXED_SAFETY)
    proto = load_protocol(proto_path)
    channel = f"hdo-{uuid.uuid4().hex[:8]}"
    emu = OdriveEmulator(
        can.Bus(interface="exo_unix", channel=channel),
        proto,
        proto.subject("S1"),
        node_id=ODRIVE_NODE,
        own_bus=True,
        watchdog_timeout_s=watchdog_s,
    )
    emu.start()
    rig = tmp_path / "rig.toml"
    lim = "".join(f"{k} = {v!r}\n" for k, v in {**RELAXED_LIMITS, "startup_timeout_s": 5.0}.items())
    rig.write_text(
        f'[can]\ninterface = "exo_unix"\nchannel = "{channel}"\n\n[imu]\nport = "{emu.imu_port}"\n\n'
        f"[limits]\n{lim}\n" + odrive_rig_extra(),
        encoding="utf-8",
    )
    cmd = [sys.executable, "-c", "from exo_cli.cli.main import main; main()", "run-trial", str(proto_path)]
    cmd += ["--plant", "rig", "--rig", str(rig), "-s", "S1", "-q", "-o", str(tmp_path / "out")]
    host = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while not emu.enables and host.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.3)
        assert emu.axis_state == odrive.CLOSED_LOOP, "the trial was not running at the kill"
        t_kill = time.perf_counter()
        os.kill(host.pid, signal.SIGKILL)
        host.wait(timeout=10)
        while emu.watchdog_tripped_s is None and time.perf_counter() < t_kill + 2.0:
            time.sleep(0.001)
        tripped, last_rx = emu.watchdog_tripped_s, emu._last_rx_s
    finally:
        if host.poll() is None:
            host.kill()
        emu.close()
    assert tripped is not None
    stall = stall_probe.frozen_s(last_rx, tripped, less_s=0.0005)
    print(
        f"HOST-DEATH odrive: the axis idled {(tripped - t_kill) * 1e3:.1f} ms after kill -9, "
        f"{(tripped - last_rx) * 1e3:.1f} ms after the host's last frame (watchdog {watchdog_s * 1e3:.0f} ms, "
        f"machine stall inside {stall * 1e3:.1f} ms)"
    )
    assert emu.axis_state == odrive.IDLE and emu.axis_error & 0x01000000
    assert tripped - last_rx - stall <= watchdog_s + TICK_S + MARGIN_S
