"""The trial's time base against the LSL clock.

The control loop's clock reports the trial's time 0 on ``time.perf_counter_ns`` when it starts
(:attr:`exo_cli.run.clock.SimClock.on_start`); that lands in a small shared array, so a writer
process sees it too. The writer's side then turns trial time into LSL time (a row of trial time
t is stamped ``lsl_at_start + t``) and records (trial time, ``pylsl.local_clock()``) pairs in the
trial file's ``/clock`` table at the start and at every flush. Both clocks are measured, never
assumed equal (on Linux both are CLOCK_MONOTONIC, and the offset comes out near 0).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

_T0_NS, _STARTED, _WALL = 0, 1, 2
_QUIET = "[log]\nlevel = -3\n"  #: liblsl's defaults, without its INFO (and end-of-stream ERR) lines on stderr
_state = {"configured": False}


def import_pylsl() -> Any:
    """pylsl, with liblsl's INFO line on stderr silenced when the user has no lsl_api.cfg of their
    own (liblsl's search order: $LSLAPICFG, ./lsl_api.cfg, ~/lsl_api/lsl_api.cfg, /etc/lsl_api/);
    a user's file is used as it is. Raises ImportError (no pylsl) or RuntimeError (no liblsl)."""
    import pylsl

    if not _state["configured"]:
        _state["configured"] = True
        own = [os.environ.get("LSLAPICFG", ""), "lsl_api.cfg", "~/lsl_api/lsl_api.cfg", "/etc/lsl_api/lsl_api.cfg"]
        if not any(p and Path(p).expanduser().is_file() for p in own):
            with contextlib.suppress(NotImplementedError, AttributeError):  # liblsl older than 1.17.7
                pylsl.set_config_content(_QUIET)
    return pylsl


def lsl_minus_perf_s(tries: int = 5) -> float:
    """``pylsl.local_clock() - time.perf_counter()`` (s), from the tightest of ``tries`` reads."""
    local_clock = import_pylsl().local_clock
    best: tuple[int, float] | None = None
    for _ in range(tries):
        p1 = time.perf_counter_ns()
        lsl = local_clock()
        p2 = time.perf_counter_ns()
        if best is None or p2 - p1 < best[0]:
            best = (p2 - p1, lsl - (p1 + p2) * 0.5e-9)
    assert best is not None
    return best[1]


class TimeBase:
    """Where trial time 0 was, shared between the control process and a writer process."""

    def __init__(self) -> None:
        self._raw = mp.get_context("spawn").RawArray("q", 3)
        self._a = np.frombuffer(self._raw, dtype=np.int64)
        self._lsl_t0: float | None = None
        self._start_recorded = False

    def __getstate__(self) -> dict[str, Any]:
        return {"raw": self._raw}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._raw = state["raw"]
        self._a = np.frombuffer(self._raw, dtype=np.int64)
        self._lsl_t0 = None
        self._start_recorded = False

    def mark_start(self, t0_ns: int, wall_time: bool = True) -> None:
        """Trial time 0 is ``t0_ns`` on ``time.perf_counter_ns`` (the loop's clock calls this)."""
        self._a[_T0_NS] = t0_ns
        self._a[_WALL] = int(wall_time)
        self._a[_STARTED] = 1

    def listener(self, wall_time: bool) -> Any:
        """A function for a clock's ``on_start`` list."""
        return lambda t0_ns: self.mark_start(t0_ns, wall_time)

    @property
    def started(self) -> bool:
        return bool(self._a[_STARTED])

    @property
    def wall_time(self) -> bool:
        return bool(self._a[_WALL])

    def lsl_at_start(self) -> float:
        """The LSL clock (s) at trial time 0. A trial whose clock never said when it started is
        taken to start now."""
        if self._lsl_t0 is None:
            if not self.started:
                self.mark_start(time.perf_counter_ns())
            self._lsl_t0 = int(self._a[_T0_NS]) * 1e-9 + lsl_minus_perf_s()
        return self._lsl_t0

    def pair(self) -> tuple[float, float] | None:
        """The next ``/clock`` pair (trial time s, LSL clock s): the start, then one measured now
        at each call while trial time is wall time; None before the start (or, for an unpaced
        simulation, after the start pair: its trial time is not wall time)."""
        if not self.started:
            return None
        if not self._start_recorded:
            self._start_recorded = True
            return 0.0, self.lsl_at_start()
        if not self.wall_time:
            return None
        local_clock = import_pylsl().local_clock
        p1 = time.perf_counter_ns()
        lsl = local_clock()
        p2 = time.perf_counter_ns()
        return ((p1 + p2) * 0.5 - int(self._a[_T0_NS])) * 1e-9, lsl

    @staticmethod
    def clock_attrs(wall_time: bool) -> dict[str, Any]:
        """The ``/clock`` group's attributes for a trial whose time is (or is not) wall time."""
        return {
            "trial_time_is_wall_time": wall_time,
            "note": (
                "LSL time = lsl_time at the start + trial time; the pairs after the first are measured at each flush"
                if wall_time
                else "simulated time, not paced: the start pair only (the stream stamps trial time t lsl_time[0] + t)"
            ),
        }
