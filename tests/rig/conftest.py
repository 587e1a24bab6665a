"""Fixtures of the rig tests (helpers in ``rig_harness.py``)."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from typing import Any

import pytest

# pseudo-terminals, and CLOCK_MONOTONIC shared between processes as time.perf_counter's clock
collect_ignore_glob = [] if sys.platform.startswith("linux") else ["test_*.py"]


@pytest.fixture(scope="session")
def stall_probe() -> Iterator[object]:
    """The machine-stall probe, running for the whole rig test session."""
    from rig_harness import PROBE_PERIOD_S, PROBE_THRESHOLD_S

    from exo_cli.rig.stall_probe import StallProbe

    probe = StallProbe(threshold_s=PROBE_THRESHOLD_S, period_s=PROBE_PERIOD_S).start()
    assert probe.clock_ok, "the probe's CLOCK_MONOTONIC is not time.perf_counter's clock"
    yield probe
    probe.stop()


@pytest.fixture(scope="session")
def lock_probe() -> Iterator[object]:
    """Late wake-ups of a thread of this process (the interpreter lock held elsewhere)."""
    from rig_harness import LockProbe

    probe = LockProbe()
    yield probe
    probe.stop()


@pytest.fixture(scope="session")
def normal_rig_trial(tmp_path_factory: pytest.TempPathFactory, stall_probe: Any, lock_probe: Any) -> Any:
    """One ``exo run-trial --plant rig`` of the end-to-end protocol (rig_harness.E2E_TIMING) on a
    normal emulated rig, its rig file with no extra table. test_rig_end_to_end (the file, the bus,
    the tracking), test_rig_realtime (the real-time settings the file records by default) and
    test_rig_directions (the normal rig beside the inverted one) each check other things of
    this same trial: it runs once, not three times (a CliTrial that completed)."""
    from rig_harness import E2E_TIMING, RELAXED_TRIAL_SAFETY, cli_trial_on_emulated_rig, write_protocol

    d = tmp_path_factory.mktemp("normal-rig-trial")
    proto_path = write_protocol(d / "short.toml", timing=E2E_TIMING, safety=RELAXED_TRIAL_SAFETY)
    run = cli_trial_on_emulated_rig(d, proto_path, stall_probe, lock_probe)
    # a trial that did not complete fails the fixture, not a test: pytest-rerunfailures then runs
    # it again for the test's rerun (it re-executes a fixture that raised, and only such a one), as
    # each of the three tests ran its own trial again before
    assert run.completed, "the shared emulated-rig trial did not complete:\n" + "\n".join(run.notes)
    return run


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "slow: runs seconds of real time (kept in the default run)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Real-time rig tests run again (at most twice) when they fail: this VM stops every CPU for
    10-170 ms, 7-13 % of the time (measured by the stall probe), and a stop of the host is exactly
    what the rig's 10 ms / 20 ms timeouts must answer. A test that fails three times fails."""
    for item in items:
        if "tests/rig/" in str(item.fspath).replace("\\", "/"):
            item.add_marker(pytest.mark.flaky(reruns=2, reruns_delay=1))
            # the slow ones (real-time loops) are xdist group "realtime" (tests/conftest.py): one at
            # a time, on one worker, as two 1 kHz loops with their emulators on a 2-core machine
            # starve each other
