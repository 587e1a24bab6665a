"""Every fault switch of the rig emulator ends in a safety stop within its timeout plus a tick.

For each switch: a short trial on the emulated rig (virtual bus, pseudo-terminal), the fault
injected 50 ms after the drive is enabled; a separate bus listener timestamps the first mode-0
DriveCommand after the injection (``time.perf_counter``); the test asserts

    latency - machine stall  <=  timeout + ticks + MARGIN_S

``timeout`` is the configured one under test (the design/rig-interface.md values); ``ticks``
the host's sampling (1 tick), plus one where the fault reaches the host in a DriveStatus
(DriveStatus comes once per received command: a value changed just after a command is seen one
tick later) or one IMU period where it comes in the next IMU frame; MARGIN_S the scheduling
allowance of ``rig_harness`` (2.5 ms: up to four thread hand-offs in this one process, 0.5 ms
each, plus tick lateness); ``machine stall`` the time the stall probe saw every CPU frozen at
once inside the interval (see ``rig_harness``). The reason must be in ``/events`` and
``abort_reason``, the file readable and ``aborted``, and mode 0 must keep coming for at least
100 ms (by the host's own send times).

Only the timeout under test has its design value; the others are relaxed so that a machine
freeze does not stop the trial for another reason first. A disturbed attempt is repeated (at
most ``ATTEMPTS``; each repeat is printed with its cause, see :func:`run_fault`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from rig_harness import (
    FAULT_TIMING,
    MARGIN_S,
    RELAXED_LIMITS,
    RELAXED_SAFETY,
    RELAXED_WATCHDOG_S,
    TICK_S,
    FaultRun,
    emulated_rig,
    machine_stall_s,
    run_on_emulated_rig,
    write_protocol,
)

from exo_cli.plant.base import FLAG_FAULT, FLAG_OVERCURRENT, FLAG_OVERTEMP
from exo_cli.protocol import load_protocol
from exo_cli.trial.reader import load_trial

pytestmark = pytest.mark.slow

ATTEMPTS = 5
AFTER_ENABLE_S = 0.05
IMU_PERIOD_S = 1.0 / 500.0  # the emulated IMU streams at 500 Hz
DRIVE_TIMEOUT_S = 0.010  # rig-interface.md
IMU_TIMEOUT_S = 0.020  # rig-interface.md
MAX_COUNTER_LAG = 5  # the protocol default
INFLIGHT_S = 0.003  # exo_cli.rig.plant.INFLIGHT_S

# (fault, options, tested safety keys, bound without the margin, reason text)
CASES: list[tuple[str, dict[str, Any], dict[str, Any], float, str]] = [
    ("drive_silent", {}, {"drive_timeout_s": DRIVE_TIMEOUT_S}, DRIVE_TIMEOUT_S + TICK_S, "no DriveStatus for"),
    ("sensors_silent", {}, {"drive_timeout_s": DRIVE_TIMEOUT_S}, DRIVE_TIMEOUT_S + TICK_S, "no DriveStatus for"),
    ("imu_stop", {}, {"imu_timeout_s": IMU_TIMEOUT_S}, IMU_TIMEOUT_S + TICK_S, "no valid IMU frame for"),
    ("imu_freeze", {}, {"imu_timeout_s": IMU_TIMEOUT_S}, IMU_TIMEOUT_S + TICK_S, "no valid IMU frame for"),
    ("imu_garbage", {}, {"imu_timeout_s": IMU_TIMEOUT_S}, IMU_TIMEOUT_S + TICK_S, "no valid IMU frame for"),
    ("imu_bad_crc", {}, {"imu_timeout_s": IMU_TIMEOUT_S}, IMU_TIMEOUT_S + TICK_S, "no valid IMU frame for"),
    # no timeout: the next frame carries it (one IMU period), the next tick sees it
    ("imu_nan", {}, {}, IMU_PERIOD_S + TICK_S, "non-finite trunk angle"),
    # no timeout: the reply to the next command carries it, the tick after reads it
    ("force_spike", {"spike_n": 1000.0, "duration_s": 0.02}, {}, 2 * TICK_S, "above the hard limit"),
    ("fault_flag", {"flags": FLAG_FAULT}, {}, 2 * TICK_S, "drive fault flags 0x02"),
    ("fault_flag", {"flags": FLAG_OVERCURRENT}, {}, 2 * TICK_S, "drive fault flags 0x04"),
    ("fault_flag", {"flags": FLAG_OVERTEMP}, {}, 2 * TICK_S, "drive fault flags 0x08"),
    ("watchdog_trip", {}, {}, 2 * TICK_S, "drive command watchdog tripped"),
    # counter_echo frozen: the lag passes max_counter_lag once that many commands older than the
    # in-flight allowance are unanswered
    (
        "ignore_commands",
        {"echo": False},
        {"max_counter_lag": MAX_COUNTER_LAG},
        INFLIGHT_S + (MAX_COUNTER_LAG + 1) * TICK_S + TICK_S,
        "counter_echo lags",
    ),
]


def run_fault(
    tmp_path: Path,
    probe: Any,
    fault: str,
    options: dict[str, Any],
    tested: dict[str, Any],
    extra_safety: dict[str, Any] | None = None,
    reason: str = "",
    bound_s: float | None = None,
    lock_probe: Any = None,
) -> FaultRun:
    """One fault on a fresh emulated rig, checked. An attempt is repeated only when it was
    disturbed: the trial stopped before the injection, or the stop missed its bound or its
    reason while, in the window, the loop was late (its /timing lateness above MARGIN_S), a
    thread of this process could not run for longer than MARGIN_S (the lock probe), one CPU
    stood still that long (the stall probe), or the emulator or the listener, the test's own
    parts, were more than 0.5 ms late. Those are scheduling, which the loop benchmark
    measures, not the safety logic under test. Anything else fails at once."""
    safety = {**RELAXED_SAFETY, **(extra_safety or {}), **tested}
    limits = {**RELAXED_LIMITS, **{k: v for k, v in tested.items() if k in RELAXED_LIMITS}}
    notes: list[str] = []
    for attempt in range(1, ATTEMPTS + 1):
        d = tmp_path / f"attempt{attempt}"
        d.mkdir()
        proto_path = write_protocol(d / "protocol.toml", timing=FAULT_TIMING, safety=safety)
        proto = load_protocol(proto_path)
        subj = proto.subject("S1")
        with emulated_rig(d, proto, subj, limits=limits, watchdog_s=RELAXED_WATCHDOG_S) as rig:
            rig.emulator.inject_after_enable(fault, AFTER_ENABLE_S, **options)
            result, plant = run_on_emulated_rig(rig, proto_path, "S1", d / "out")
            t_enable = rig.listener.first_enable() or 0.0
            t_inj = rig.emulator.stats.injected.get(fault)
            # the stop: the first mode-0 frame once the drive was enabled; and when the host sent
            # it (its own send time, looked up by the frame's counter)
            stop = rig.listener.first_mode0_frame_after(t_enable)
            t_stop = stop.t if stop is not None else None
            sent = plant.link.send_times[stop.counter] if stop is not None else 0.0
            span, count = rig.listener.hold_after(t_stop, plant) if t_stop is not None else (0.0, 0)
        o = result.outcomes[0]
        if t_inj is None or t_stop is None or sent < t_inj:
            t_end = t_stop or t_enable
            notes.append(
                f"attempt {attempt}: stopped before the injection ({o.reason}); longest machine "
                f"stall before it {probe.longest(t_enable - 0.05, t_end) * 1e3:.0f} ms"
            )
            continue
        run = FaultRun(
            fault=fault,
            status=o.status,
            reason=o.reason,
            path=o.path,
            injected_s=t_inj,
            first_mode0_s=t_stop,
            stall_s=machine_stall_s(probe, t_inj - 0.001, t_stop),
            attempts=attempt,
            mode0_frames=count,
            mode0_span_s=span,
            extra={"plant": plant.stats(), "notes": notes},
        )
        if bound_s is None:
            # no latency to check (the caller checks its own); a stop for another reason while
            # a CPU stood still, or the loop ran late, is a disturbed attempt like any other
            if reason in o.reason:
                return run
            cpu = probe.longest(t_inj - 0.001, t_stop)
            late = loop_lateness_before_stop(run)
            if max(cpu, late) > MARGIN_S:
                notes.append(
                    f"attempt {attempt}: {o.reason!r}; a CPU stalled {cpu * 1e3:.1f} ms, the loop "
                    f"was {late * 1e3:.1f} ms late"
                )
                continue
            return run
        ok = o.status == "aborted" and reason in o.reason and run.net_latency_s <= bound_s + MARGIN_S
        if ok:
            return run
        late = loop_lateness_before_stop(run)
        held = lock_probe.longest(t_inj - 0.001, t_stop) if lock_probe is not None else 0.0
        cpu = probe.longest(t_inj - 0.001, t_stop)
        # the emulator's own delay: its next frame carrying the fault should follow the injection
        # within one command (1 ms) or IMU (2 ms) period
        period = IMU_PERIOD_S if fault.startswith("imu_") else TICK_S
        effect = rig.emulator.stats.effect.get(fault, t_inj)
        emu_late = effect - t_inj - period
        # and the listener's: it received the frame this long after the host sent it
        listener_late = t_stop - sent
        disturbed = max(late, held, cpu) > MARGIN_S or max(emu_late, listener_late) > 0.0005
        if disturbed:
            notes.append(
                f"attempt {attempt}: {o.reason!r} {run.net_latency_s * 1e3:.1f} ms net; in the window the "
                f"loop was {late * 1e3:.1f} ms late, the interpreter lock held {held * 1e3:.1f} ms, a CPU "
                f"stalled {cpu * 1e3:.1f} ms, the emulator {max(emu_late, 0.0) * 1e3:.1f} ms and the "
                f"listener {listener_late * 1e3:.1f} ms late"
            )
            continue
        return run  # undisturbed and wrong: check_stopped says why
    pytest.fail(f"{fault}: every attempt was disturbed: " + "; ".join(notes))


def loop_lateness_before_stop(run: FaultRun) -> float:
    """The loop's worst tick lateness (/timing) from the injection to the stop."""
    trial = load_trial(run.path)
    assert trial.timing is not None
    stops = [e.tick for e in trial.events if e.kind not in ("tare",)]
    if not stops:
        return 0.0
    k1 = stops[0]
    k0 = max(0, k1 - int(run.latency_s / TICK_S) - 2)
    return float(trial.timing["lateness"][k0 : k1 + 1].max())


def check_stopped(run: FaultRun, reason: str, bound_s: float) -> None:
    notes = run.extra.get("notes") or []
    print(
        f"LATENCY {run.fault}: {run.latency_s * 1e3:.2f} ms from injection to the first mode-0 frame "
        f"(machine stall inside {run.stall_s * 1e3:.2f} ms, net {run.net_latency_s * 1e3:.2f} ms; "
        f"bound {bound_s * 1e3:.1f} + {MARGIN_S * 1e3:.1f} ms; attempt {run.attempts}; "
        f"{run.mode0_frames} mode-0 frames over {run.mode0_span_s * 1e3:.0f} ms)"
        + (f" [{'; '.join(notes)}]" if notes else "")
    )
    assert run.status == "aborted" and reason in run.reason, run.reason
    assert run.net_latency_s <= bound_s + MARGIN_S, (
        f"{run.fault}: mode 0 {run.net_latency_s * 1e3:.2f} ms after the injection (net of "
        f"{run.stall_s * 1e3:.2f} ms machine stall), bound {(bound_s + MARGIN_S) * 1e3:.2f} ms"
    )
    # the stop keeps sending mode 0 for at least 100 ms (rig-interface.md)
    assert run.mode0_span_s >= 0.1 and run.mode0_frames >= 90
    trial = load_trial(run.path)
    assert trial.status == "aborted" and reason in str(trial.attrs["abort_reason"])
    assert any(reason in e.message for e in trial.events), [e.message for e in trial.events]
    assert trial.n_samples > 0 and trial.timing is not None


@pytest.mark.parametrize(
    ("fault", "options", "tested", "bound_s", "reason"),
    CASES,
    ids=[f"{c[0]}-{c[1].get('flags', '')}".rstrip("-") for c in CASES],
)
def test_fault_stops_within_its_timeout(
    tmp_path: Path,
    stall_probe: Any,
    lock_probe: Any,
    fault: str,
    options: dict[str, Any],
    tested: dict[str, Any],
    bound_s: float,
    reason: str,
) -> None:
    run = run_fault(
        tmp_path, stall_probe, fault, options, tested, reason=reason, bound_s=bound_s, lock_probe=lock_probe
    )
    check_stopped(run, reason, bound_s)


def test_drive_that_answers_but_does_not_follow(tmp_path: Path, stall_probe: Any) -> None:
    """ignore_commands with the echo advancing: the drive keeps its last command while the
    controller's reference moves on. The supervisor's follow check (|velocity_ref - velocity|
    above follow_error_rad_s for follow_time_s) stops it; the clock starts when the error
    crosses the threshold (read from the trial file), not at the injection."""
    follow = {"follow_error_rad_s": 2.0, "follow_time_s": 0.05}
    run = run_fault(
        tmp_path, stall_probe, "ignore_commands", {"echo": True}, {}, extra_safety=follow, reason="does not follow"
    )
    trial = load_trial(run.path)
    s = trial.signals
    t_rel = s["time"]
    # the tick the error first exceeded the threshold after the injection (file time base: the
    # loop's clock; the injection in the same base is the first tick whose command was ignored)
    err = abs(s["velocity_ref"] - s["motor_velocity"])
    assert run.status == "aborted" and "does not follow" in run.reason, run.reason
    over = [i for i in range(len(err)) if err[i] > follow["follow_error_rad_s"]]
    assert over, "the error never crossed the threshold"
    stop_tick = next(e.tick for e in trial.events if "does not follow" in e.message)
    # consecutive ticks over the threshold up to the stop: exactly follow_time_s of them
    k = stop_tick
    while k - 1 >= 0 and err[k - 1] > follow["follow_error_rad_s"]:
        k -= 1
    onset_to_stop_s = t_rel[stop_tick] - t_rel[k]
    print(
        f"LATENCY not-following: onset to stop {onset_to_stop_s * 1e3:.1f} ms (follow_time_s 50 ms); "
        f"injection to mode 0 {run.latency_s * 1e3:.1f} ms"
    )
    assert onset_to_stop_s <= follow["follow_time_s"] + TICK_S + MARGIN_S + run.stall_s
    assert run.latency_s < 1.0
    assert trial.status == "aborted" and any("does not follow" in e.message for e in trial.events)
