"""``[realtime]`` on the emulated rig, through ``exo run-trial --plant rig``: what was applied is in
the trial file (attributes ``realtime_*`` of ``/timing``), and a setting the system refuses (here
a CPU that does not exist) costs one line of output, never the trial."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
from rig_harness import (
    E2E_TIMING,
    RELAXED_LIMITS,
    RELAXED_TRIAL_SAFETY,
    RELAXED_WATCHDOG_S,
    emulated_rig,
    run_trial_cli,
    write_protocol,
)

from exo_cli.protocol import load_protocol
from exo_cli.trial.reader import load_trial

pytestmark = pytest.mark.slow
#: a stop with the loop this late somewhere is one a freeze of this shared machine explains: repeated
DISTURBED_S = 0.02


def _run_trial(tmp_path: Path, realtime_toml: str) -> tuple[Any, str]:
    proto_path = write_protocol(tmp_path / "p.toml", timing=E2E_TIMING, safety=RELAXED_TRIAL_SAFETY)
    proto = load_protocol(proto_path)
    for attempt in range(1, 4):
        d = tmp_path / f"attempt{attempt}"
        d.mkdir()
        with emulated_rig(
            d,
            proto,
            proto.subject("S1"),
            limits=RELAXED_LIMITS,
            watchdog_s=RELAXED_WATCHDOG_S,
            rig_extra=realtime_toml,
        ) as rig:
            res = run_trial_cli(proto_path, rig.rig_path, d / "out")
        m = re.search(r"wrote (\S+) \((\w+)", res.output)
        assert m, res.output
        trial = load_trial(m.group(1))
        late = float(trial.timing_attrs.get("lateness_max_s", 0.0))
        if res.exit_code == 0 or late < DISTURBED_S:
            return trial, res.output
        print(f"attempt {attempt}: {trial.attrs['abort_reason']} with the loop {late * 1e3:.0f} ms late: repeated")
    return trial, res.output


# not shared_cores: its loop runs without the real-time priority it refuses (priority = 0), so a
# loaded machine makes it late and stops it, and it repeats (16 s, 15 s of CPU beside load 3.6)
def test_a_refused_setting_is_one_line_and_the_trial_runs(tmp_path: Path) -> None:
    trial, out = _run_trial(
        tmp_path, "[realtime]\npriority = 0\ncpu = 4095\nlock_memory = false\ncpu_dma_latency_us = -1\n"
    )
    assert trial.status == "complete", trial.attrs["abort_reason"]
    lines = [line for line in out.splitlines() if "real-time settings" in line]
    assert len(lines) == 1, out
    assert "CPU 4095 does not exist or is not available here" in lines[0] and "rig.toml" in lines[0]
    a = trial.timing_attrs
    assert a["realtime_cpu"] == -1 and "CPU 4095" in str(a["realtime_refused"])
    assert a["realtime_policy"] == "SCHED_OTHER" and a["realtime_memory_locked"] == 0
    assert a["realtime_requested"] == "priority=0 cpu=4095 lock_memory=false cpu_dma_latency_us=-1"
    assert a["realtime_cpu_dma_latency_us"] == -1


def test_what_was_applied_is_in_the_file(normal_rig_trial: Any) -> None:
    """The defaults (SCHED_FIFO 80, any CPU, memory locked), or, where this machine refuses
    them, the refusal: either way the file says which. The trial: conftest.normal_rig_trial, a
    rig file without a [realtime] table (the defaults), shared with test_rig_end_to_end."""
    assert normal_rig_trial.completed, "\n".join(normal_rig_trial.notes)
    trial, out = load_trial(normal_rig_trial.path), normal_rig_trial.result.output
    assert trial.status == "complete", trial.attrs["abort_reason"]
    a = trial.timing_attrs
    assert a["realtime_requested"] == "priority=80 cpu=-1 lock_memory=true cpu_dma_latency_us=0"
    refused = str(a["realtime_refused"])
    assert (a["realtime_cpu_dma_latency_us"] == 0) == ("CPU wake-up latency" not in refused)
    if a["realtime_policy"] == "SCHED_FIFO":
        assert a["realtime_priority"] == 80 and "SCHED_FIFO" not in refused
    else:
        assert "SCHED_FIFO" in refused and "real-time settings" in out
    assert bool(a["realtime_memory_locked"]) == ("memory not locked" not in refused)
    assert a["realtime_rt_runtime_us"] != 0
