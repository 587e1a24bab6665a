"""Every stop of a CiA 402 rig (design/drives.md), timed like the exo-rig-v1 ones (test_rig_faults):
the fault injected 50 ms after the trial's enable on the emulated drive; a separate bus listener
timestamps the host's RPDOs; the stop is the first controlword after the injection that is not
"enable operation" and must be quick stop (0x0002), followed by disable voltage (0x0000), held
at least 100 ms; the reason in the file's abort_reason and /events. Bound: the timeout under
test (rig-interface.md's values; a missing drive heartbeat: the consumer time) plus the host's
sampling (one tick, one more where the fault reaches the host in the next TPDO, one IMU period
for the IMU) plus MARGIN_S, net of machine stalls (rig_harness). Latencies are measured from
the injection and, where the fault is a silence, from the last good frame the emulator sent.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from drive_harness import HEARTBEAT_ID, TPDO_IDS, cia402_rig_extra, emulated_drive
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
from exo_cli.rig.drives import emcy as cia
from exo_cli.trial.reader import load_trial

pytestmark = pytest.mark.slow
ATTEMPTS = 8
AFTER_ENABLE_S = 0.05
DRIVE_TIMEOUT_S = 0.010
IMU_TIMEOUT_S = 0.020
HEARTBEAT_TIMEOUT_S = 0.020  # design/drives.md: 2 x heartbeat_s
IMU_PERIOD_S = 1.0 / 500.0

# (fault, options, tested limits, heartbeat timeout, bound without the margin, reason, from last frame)
CASES: list[tuple[str, dict[str, Any], dict[str, Any], float, float, str, str]] = [
    (
        "drive_silent",
        {},
        {"drive_timeout_s": DRIVE_TIMEOUT_S},
        0.2,
        DRIVE_TIMEOUT_S + TICK_S,
        "no DriveStatus for",
        "tpdo",
    ),
    (
        "sensors_silent",
        {},
        {"drive_timeout_s": DRIVE_TIMEOUT_S},
        0.2,
        DRIVE_TIMEOUT_S + TICK_S,
        "no DriveStatus",
        "tpdo",
    ),
    ("emcy", {"code": 0x2310, "register": 0x03}, {}, 0.2, 2 * TICK_S, "EMCY 0x2310 (Current", ""),
    ("fault_state", {}, {}, 0.2, 2 * TICK_S, "statusword 0x", ""),
    (
        "heartbeat_stop",
        {},
        {},
        HEARTBEAT_TIMEOUT_S,
        HEARTBEAT_TIMEOUT_S + TICK_S,
        "drive heartbeat (1017h) missing",
        "hb",
    ),
    ("force_spike", {"spike_n": 1000.0, "duration_s": 0.02}, {}, 0.2, 2 * TICK_S, "above the hard limit", ""),
    ("imu_stop", {}, {"imu_timeout_s": IMU_TIMEOUT_S}, 0.2, IMU_TIMEOUT_S + TICK_S, "no valid IMU frame for", ""),
]


def run_cia402_fault(
    tmp_path: Path,
    probe: Any,
    fault: str,
    options: dict[str, Any],
    tested: dict[str, Any],
    hb_timeout: float,
    reason: str,
    bound_s: float,
    last_kind: str = "",
) -> dict[str, Any]:
    safety = {**RELAXED_SAFETY, **tested}
    limits = {**RELAXED_LIMITS, **{k: v for k, v in tested.items() if k in RELAXED_LIMITS}}
    notes = []
    for attempt in range(1, ATTEMPTS + 1):
        d = tmp_path / f"attempt{attempt}"
        d.mkdir()
        proto_path = write_protocol(d / "protocol.toml", timing=FAULT_TIMING, safety=safety)
        proto = load_protocol(proto_path)
        # the heartbeat case: the drive's heartbeat every 5 ms, lost after 20 ms (a 15 ms stall of the
        # emulator is not a lost heartbeat); the emulated drive's own consumer of the host's kept at
        # 0.2 s, so that a stall of this loaded machine does not fault it first (its own test:
        # test_cia402_host_death)
        hb_s = 0.005 if hb_timeout < 0.1 else 0.01
        extra = cia402_rig_extra(heartbeat_timeout_s=hb_timeout, heartbeat_s=hb_s)
        emu_kw = {"consumer_min_s": 0.2}
        with emulated_drive(
            d, proto, proto.subject("S1"), "cia402", limits=limits, rig_extra=extra, emulator=emu_kw
        ) as rig:
            emu = rig.emulator
            emu.inject_after_enable(fault, AFTER_ENABLE_S, **options)
            result, _plant = run_on_emulated_rig(rig, proto_path, "S1", d / "out")
            frames = list(rig.listener.frames)
            t_inj = emu.stats.injected.get(fault)
            t_enable = emu.enables[-1] if emu.enables else None
            listener = rig.listener
        o = result.outcomes[0]
        # the stop: the first controlword after the trial's enable that is not "enable operation"
        after = [f for f in frames if t_enable is not None and f.t > t_enable and f.word != cia.CW_ENABLE]
        if t_inj is None or not after or after[0].t < t_inj or reason not in o.reason:
            notes.append(f"attempt {attempt}: {o.status} {o.reason!r} (stopped before the injection)")
            continue
        stop = after[0]
        latency = stop.t - t_inj
        stall = machine_stall_s(probe, t_inj - 0.001, stop.t)
        if latency - stall > bound_s + MARGIN_S and probe.longest(t_inj - 0.001, stop.t) > MARGIN_S:
            notes.append(f"attempt {attempt}: {latency * 1e3:.1f} ms with a CPU stall inside")
            continue
        ids = {"tpdo": TPDO_IDS - {0x181} if fault == "sensors_silent" else TPDO_IDS, "hb": {HEARTBEAT_ID}}
        last = listener.last_before(ids[last_kind], t_inj + 1e-4) if last_kind else None
        return {
            "outcome": o,
            "frames": after,
            "latency_s": latency,
            "net_s": latency - stall,
            "from_last_good_s": stop.t - (last if last is not None else t_inj),
            "attempt": attempt,
            "notes": notes,
        }
    pytest.fail(f"{fault}: every attempt was disturbed: " + "; ".join(notes))


@pytest.mark.parametrize(
    ("fault", "options", "tested", "hb_timeout", "bound_s", "reason", "last"), CASES, ids=[c[0] for c in CASES]
)
def test_cia402_fault_stops(
    tmp_path: Path,
    stall_probe: Any,
    fault: str,
    options: dict[str, Any],
    tested: dict[str, Any],
    hb_timeout: float,
    bound_s: float,
    reason: str,
    last: str,
) -> None:
    run = run_cia402_fault(tmp_path, stall_probe, fault, options, tested, hb_timeout, reason, bound_s, last)
    o, after = run["outcome"], run["frames"]
    print(
        f"LATENCY cia402 {fault}: {run['latency_s'] * 1e3:.2f} ms from the injection to quick stop "
        f"(net {run['net_s'] * 1e3:.2f} ms, from the last good frame {run['from_last_good_s'] * 1e3:.2f} ms; "
        f"bound {bound_s * 1e3:.1f} + {MARGIN_S * 1e3:.1f} ms; attempt {run['attempt']})"
    )
    assert o.status == "aborted" and reason in o.reason, o.reason
    assert run["net_s"] <= bound_s + MARGIN_S
    # quick stop first, then disable voltage; nothing but those two from the stop on, for >= 100 ms
    words = [f.word for f in after]
    assert words[0] == cia.CW_QUICK_STOP, [hex(w) for w in words[:5]]
    assert set(words) <= {cia.CW_QUICK_STOP, cia.CW_DISABLE_VOLTAGE} and words[-1] == cia.CW_DISABLE_VOLTAGE
    assert after[-1].t - after[0].t >= 0.099
    trial = load_trial(o.path)
    assert trial.status == "aborted" and reason in str(trial.attrs["abort_reason"])
    assert any(reason in e.message for e in trial.events)
