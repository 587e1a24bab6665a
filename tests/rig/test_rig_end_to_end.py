"""``exo run-trial PROTOCOL --plant rig --rig RIG.toml`` against the rig emulator (python-can
``virtual`` bus, a pseudo-terminal): a shortened protocol completes, the file is ``complete``
and tracks like the simulated plant; Ctrl-C and SIGTERM stop it safely.

The drive and IMU timeouts are relaxed here (0.1 s, 0.2 s; the emulator's watchdog 0.2 s): the
machines these tests run on freeze as a whole for tens of milliseconds a few times a second
(``exo_cli.rig.stall_probe``), which trips the design values on a healthy rig, correctly. The
design values themselves are what ``test_rig_faults`` checks.
"""

from __future__ import annotations

import os
import re
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rig_harness import (
    FAULT_TIMING,
    MARGIN_S,
    RELAXED_LIMITS,
    RELAXED_SAFETY,
    RELAXED_TRIAL_SAFETY,
    RELAXED_WATCHDOG_S,
    TICK_S,
    emulated_rig,
    machine_stall_s,
    run_on_emulated_rig,
    write_protocol,
)

from exo_cli.protocol import load_protocol
from exo_cli.run.session import SessionOptions, run_session, tracking_rmse
from exo_cli.trial.reader import load_trial

pytestmark = pytest.mark.slow
ATTEMPTS = 4


def test_run_trial_on_the_emulated_rig(tmp_path: Path, normal_rig_trial: Any) -> None:
    """The shared trial of conftest.normal_rig_trial: repeated only where a stall explains a stop."""
    run = normal_rig_trial
    assert run.explained and run.completed, "\n".join(run.notes)
    res, frames, proto_path = run.result, run.frames, run.proto_path
    proto = load_protocol(proto_path)
    subj = proto.subject("S1")
    out = res.output
    m = re.search(r"wrote (\S+) \(complete, (\d+) samples\)", out)
    assert m, out
    trial = load_trial(m.group(1))
    assert trial.status == "complete" and trial.attrs["plant"] == "rig" and int(trial.attrs["seed"]) == -1
    assert trial.n_samples == int(m.group(2)) == load_protocol(proto_path).body.timing.n_ticks
    # the tare with the subject upright is recorded
    tare = trial.groups.get("tare") or {}
    assert "trunk_angle_zero_rad" in tare and "force_offset_n" in tare, trial.groups.keys()
    # /timing per tick and summarised (design/trial-format.md)
    assert trial.timing is not None and set(trial.timing) >= {"period", "compute", "lateness", "prefetch"}
    assert {"lateness_p99_s", "late_ticks"} <= set(trial.timing_attrs)
    # the inputs were received before each deadline, by the loop's own thread (the prefetch)
    pre = trial.timing["prefetch"]
    assert np.all(np.isfinite(pre)) and np.all(pre >= 0) and np.median(pre) > 0
    # what was run on: the rig file, the DBC file, the limits actually enforced
    plant = trial.config["plant"]
    assert plant["kind"] == "rig" and plant["dbc"]["sha256"]
    assert plant["safety_applied"]["drive_timeout_s"] == RELAXED_TRIAL_SAFETY["drive_timeout_s"]
    # the cues for the subject, in order
    cues = [line for line in out.splitlines() if line.startswith("cue: ")]
    assert [c.split(": ", 1)[1].split(":")[0] for c in cues[2:5]] == ["cycle 1/1", "cycle 1/1", "last cycle done"]
    # a disabled drive at the end: the last frames on the bus are mode 0, for at least 100 ms
    tail = [f for f in frames if f.t > frames[-1].t - 0.2]
    assert frames[-1].mode == 0
    zeros = [f for f in frames if f.mode == 0 and f.t >= max(f2.t for f2 in frames if f2.mode != 0)]
    assert zeros[-1].stamp - zeros[0].stamp >= 0.099 and tail
    assert run.sessions == 1
    # tracking like the simulated plant of the same protocol and seed (the rig adds real
    # transport and scheduling in place of the simulated CAN delays)
    rig_rmse, peak, _ = tracking_rmse_of(trial)
    sim = run_session(proto, [subj], SessionOptions(out=tmp_path / "sim", seed=0))
    sim_rmse, sim_peak, _ = tracking_rmse(sim)
    print(f"RMSE rig {rig_rmse:.2f} N vs sim {sim_rmse:.2f} N (peak reference {peak:.0f} / {sim_peak:.0f} N)")
    assert 0.3 <= rig_rmse / sim_rmse <= 3.0
    assert peak == pytest.approx(sim_peak, rel=0.2)


def tracking_rmse_of(trial: Any) -> tuple[float, float, float]:
    import numpy as np

    s = trial.signals
    inside = s["cycle"] >= 0
    e = s["force"][inside] - s["force_ref"][inside]
    rmse = float(np.sqrt(np.mean(e**2)))
    peak = float(s["force_ref"][inside].max())
    return rmse, peak, 100 * rmse / peak


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_during_a_rig_run_stops_safely(tmp_path: Path, stall_probe: Any, signum: int) -> None:
    """The signal handler asks the loop to stop; the next tick sends mode 0 (bound: one tick
    plus the margin, net of machine stalls), holds it 100 ms, and the file closes aborted."""
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signal handlers need the main thread")
    name = signal.Signals(signum).name
    notes = []
    for attempt in range(1, ATTEMPTS + 1):
        d = tmp_path / f"attempt{attempt}"
        d.mkdir()
        proto_path = write_protocol(d / "p.toml", timing=FAULT_TIMING, safety=RELAXED_SAFETY)
        proto = load_protocol(proto_path)
        with emulated_rig(d, proto, proto.subject("S1"), limits=RELAXED_LIMITS, watchdog_s=RELAXED_WATCHDOG_S) as rig:
            sent: dict[str, float] = {}

            def kill_after_enable(rig: Any = rig, sent: dict[str, float] = sent) -> None:
                deadline = time.perf_counter() + 5.0
                while rig.listener.first_enable() is None and time.perf_counter() < deadline:
                    time.sleep(0.002)
                time.sleep(0.05)
                sent["t"] = time.perf_counter()
                os.kill(os.getpid(), signum)

            killer = threading.Thread(target=kill_after_enable, daemon=True)
            killer.start()
            result, plant = run_on_emulated_rig(rig, proto_path, "S1", d / "out")
            killer.join(timeout=5.0)
            t_kill = sent.get("t")
            t_stop = rig.listener.first_mode0_after(t_kill) if t_kill else None
            span, count = rig.listener.hold_after(t_stop, plant) if t_stop is not None else (0.0, 0)
        o = result.outcomes[0]
        if t_kill is None or t_stop is None or name not in o.reason:
            notes.append(f"attempt {attempt}: {o.status} {o.reason!r} before the signal")
            continue
        latency = t_stop - t_kill
        net = latency - machine_stall_s(stall_probe, t_kill, t_stop)
        print(
            f"LATENCY {name}: {latency * 1e3:.2f} ms from the signal to the first mode-0 frame (net {net * 1e3:.2f} ms)"
        )
        trial = load_trial(o.path)
        late = float(trial.timing["lateness"].max()) if trial.timing is not None else 0.0
        if net > TICK_S + MARGIN_S and late > MARGIN_S:
            notes.append(f"attempt {attempt}: {net * 1e3:.1f} ms net with the loop {late * 1e3:.1f} ms late")
            continue
        assert net <= TICK_S + MARGIN_S
        assert o.status == "aborted" and o.reason == f"stopped by {name}"
        assert trial.status == "aborted" and trial.attrs["abort_reason"] == f"stopped by {name}"
        assert any(e.kind == "interrupt" and name in e.message for e in trial.events)
        assert span >= 0.099 and count >= 90
        return
    pytest.fail("; ".join(notes))
