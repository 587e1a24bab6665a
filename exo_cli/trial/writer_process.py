"""The trial writer of a real-time run, in its own process.

h5py keeps the interpreter lock for the whole of every call: one drain of 100 rows into a rig
file (16 datasets and a flush) took 1.5 ms at the median and 25 ms at worst on the 2-core
development VM. A writer *thread* therefore delays the 1 kHz loop by up to that much once per
flush interval, so 1-2 % of ticks start late whatever the machine (measured:
``benchmarks/bench_rig_loop.py``). :class:`ProcessWriter` moves h5py out of the control
process. The control loop fills a :class:`~exo_cli.trial.writer.SampleBuffer` in shared memory
exactly as before and bumps its row count; a spawned child maps the same memory, appends the
new rows and flushes every ``interval_s``, as :class:`~exo_cli.trial.writer.BackgroundWriter`
does in a thread, and publishes the rows it has flushed (the buffer is a ring: the loop reuses
their slots). The loop's only costs are a shared flag read per tick and a pipe message per
event.

What happens when one side dies:

- the control process dies (kill -9): the child sees its pipe close, writes every row the loop
  had recorded (the shared memory outlives the parent), adds an event and closes the files
  ``aborted``. The drive's own 20 ms command watchdog has stopped the motor by then.
- the child dies or stops flushing: :attr:`ProcessWriter.error` says so at the next tick (the
  flag), within 100 ticks (the process is gone) or after 1 s without a flush (hung), and the
  loop stops the motor. Afterwards :meth:`ProcessWriter.finish` writes the missing rows from
  the shared memory itself and closes the files ``aborted`` with the reason (the ring holds
  them: the loop never overwrites a row the child has not flushed).
- a write fails in the child (a full disk): the loop stops the motor as above, and
  :meth:`ProcessWriter.salvage` has the child close each file ``aborted`` with the rows of its
  last good flush.

The child ignores SIGINT and SIGTERM: Ctrl-C reaches the whole process group, and the control
process answers it with a safe stop and then tells the child to finish.
"""

from __future__ import annotations

import atexit
import multiprocessing as mp
import signal
import time
from collections.abc import Mapping, Sequence
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from exo_cli.errors import ExoError
from exo_cli.trial.schema import STATUS_ABORTED
from exo_cli.trial.writer import (
    DISK_FULL,
    BackgroundWriter,
    SampleBuffer,
    TrialWriter,
    is_disk_full,
    stored_event,
)

#: slots of the shared state array
_ERROR, _FLUSHES, _LAST_FLUSH_NS = 0, 1, 2
STALE_S = 1.0  #: no flush for this long: the child is hung
LIVENESS_EVERY = 100  #: ticks between two checks that the child still runs
START_TIMEOUT_S = 30.0
FINISH_TIMEOUT_S = 60.0
PARENT_DIED = "the control process ended without closing the trial (killed?); every recorded row was kept"


def _serve(
    conn: Connection,
    paths: Sequence[str],
    fsync: bool,
    parts: tuple[dict[str, Any], list[str], int, int],
    interval_s: float,
    state_raw: Any,
    sink_specs: Sequence[Any] = (),
    timebase: Any = None,
    record: Any = None,
) -> None:
    """The child: append and flush until told to finish, or until the parent is gone. The
    sinks (the LSL outlets, :mod:`exo_cli.stream.lsl`) and the recorder of external streams
    (``record``: :class:`exo_cli.stream.record.RecordSetup`) are opened here, beside h5py."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    state = np.frombuffer(state_raw, dtype=np.int64)
    try:
        buffer = SampleBuffer.from_shared_parts(parts)
        writers = [TrialWriter.reopen(p, fsync=fsync) for p in paths]
        bg = BackgroundWriter(
            writers, buffer, interval_s=interval_s, clock_pair=timebase.pair if timebase is not None else None
        )
    except Exception as err:
        conn.send(("error", f"the writer process could not open the files: {err}"))
        return
    if sink_specs:
        from exo_cli.stream.lsl import open_sinks

        opened, notes = open_sinks(sink_specs)
        bg.sinks = list(opened)
        for note in notes:
            bg.event(None, 0.0, 0, "stream", note[:200])
    if record is not None:
        try:
            bg.recorders = [record.open(bg.event_now)]
        except Exception as err:  # never the trial's: one event says why nothing is recorded
            bg.event(None, 0.0, 0, "stream-lost", f"the LSL streams could not be recorded ({err})"[:200])
    conn.send(("ready",))
    failed = False

    def fail(err: BaseException) -> None:
        nonlocal failed
        failed = True
        state[_ERROR] = 1
        conn.send(("error", DISK_FULL if is_disk_full(err) else (str(err) or type(err).__name__)))

    while True:
        try:
            has_msg = conn.poll(interval_s / 2)
            msg = conn.recv() if has_msg else None
        except (EOFError, OSError):
            if not failed:  # the parent is gone: keep everything it recorded
                try:
                    n = buffer.count
                    bg.event(None, buffer.time_at(0, n - 1), n, "error", PARENT_DIED)
                    bg.finish([(STATUS_ABORTED, PARENT_DIED)] * len(writers))
                except Exception:
                    bg.abandon()
            return
        try:
            if msg is None:
                if not failed:
                    bg.drain_if_due()
                    if bg.error is not None:
                        raise bg.error
                    state[_FLUSHES] = bg.flushes
                    state[_LAST_FLUSH_NS] = int(bg.last_flush_wall * 1e9)  # time.monotonic, in ns
            elif msg[0] == "event":
                bg.event(*msg[1:])
            elif msg[0] == "group_attrs":
                bg.set_group_attrs(*msg[1:])
            elif msg[0] == "finish":
                if failed:
                    bg.abandon()
                    conn.send(("done", "the files were left as they were after the failed write"))
                else:
                    bg.finish(msg[1])
                    conn.send(("done", None))
                return
            elif msg[0] == "abandon":
                bg.abandon()
                conn.send(("done", None))
                return
            elif msg[0] == "salvage":
                for ev in msg[2]:  # what the loop reported after the failure (the stop)
                    bg.event(*ev)
                conn.send(("done", bg.salvage(msg[1])))
                return
        except Exception as err:
            fail(err)


class ProcessWriter:
    """Same interface as :class:`~exo_cli.trial.writer.BackgroundWriter`, h5py in a child process.

    ``writers`` are the files the caller created (so that a file that exists, or a folder that
    cannot be written, is reported before anything starts); they are detached here and the
    child reopens them. ``buffer`` must be shared (``SampleBuffer.allocate(..., shared=True)``).
    """

    def __init__(
        self,
        writers: Sequence[TrialWriter],
        buffer: SampleBuffer,
        interval_s: float = 0.1,
        *,
        sink_specs: Sequence[Any] = (),
        timebase: Any = None,
        record: Any = None,
    ) -> None:
        if not 0 < interval_s <= 0.5:
            raise ValueError("the flush interval must be in (0, 0.5] s")
        self.buffer = buffer
        self.interval_s = interval_s
        self.paths = [w.path for w in writers]
        self.fsync = any(w.fsync for w in writers)
        self.inline = False  #: kept for the loop's interface: the child always writes by itself
        self._error: str | None = None
        self._checks = 0
        self._pending_attrs: list[tuple[int, str, dict[str, Any]]] = []
        self._events: list[tuple[int | None, float, int, str, str]] = []
        self._unsent: list[tuple[int | None, float, int, str, str]] = []
        ctx = mp.get_context("spawn")
        self._state_raw = ctx.RawArray("q", 3)
        self._state = np.frombuffer(self._state_raw, dtype=np.int64)
        parts = buffer.shared_parts()
        for w in writers:
            w.detach()
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_serve,
            args=(
                child,
                [str(p) for p in self.paths],
                self.fsync,
                parts,
                interval_s,
                self._state_raw,
                list(sink_specs),
                timebase,
                record,
            ),
            name="exo-trial-writer",
            daemon=False,  # a daemon would be sent SIGTERM at exit, which the child ignores
        )
        self._child_conn = child
        self._done = False

    # --- the loop's side --------------------------------------------------------------------
    def start(self) -> None:
        self._proc.start()
        self._child_conn.close()
        # if this process exits without finish() (an unexpected exception), close the pipe
        # before multiprocessing joins the child: it then keeps every row and closes the files
        atexit.register(self._at_exit)
        if not self._conn.poll(START_TIMEOUT_S):
            self._proc.kill()
            raise ExoError(
                f"{self.paths[0].parent}: the trial writer process did not start within {START_TIMEOUT_S:g} s."
            )
        try:
            msg = self._conn.recv()
        except EOFError:
            msg = ("error", f"the writer process ended at start (exit code {self._proc.exitcode})")
        if msg[0] != "ready":
            self._proc.join(5.0)
            raise ExoError(f"{self.paths[0].parent}: {msg[1]}.")
        self._state[_LAST_FLUSH_NS] = time.monotonic_ns()

    @property
    def flushes(self) -> int:
        return int(self._state[_FLUSHES])

    #: a loop that runs many ticks per call (exo_cli.run.sim_block) runs at most this many
    #: between two looks at :attr:`error`, and says how many with :meth:`ticks_run`
    check_every_ticks = LIVENESS_EVERY

    def ticks_run(self, n: int) -> None:
        """``n`` ticks ran since the loop last read :attr:`error` (the liveness check counts ticks)."""
        self._checks += max(0, n - 1)

    @property
    def error(self) -> str | None:
        """Why the files are not being written (checked by the loop every tick), or None."""
        if self._error is None:
            if self._state[_ERROR]:
                self._error = self._receive_error()
            else:
                self._checks += 1
                if self._checks >= LIVENESS_EVERY:
                    self._checks = 0
                    if not self._proc.is_alive():
                        self._error = f"the writer process ended (exit code {self._proc.exitcode})"
                    elif time.monotonic_ns() - int(self._state[_LAST_FLUSH_NS]) > STALE_S * 1e9:
                        self._error = f"the writer process has not flushed for more than {STALE_S:g} s"
        return self._error

    def _receive_error(self) -> str:
        try:
            while self._conn.poll(1.0):
                msg = self._conn.recv()
                if msg[0] == "error":
                    return str(msg[1])
        except (EOFError, OSError):
            pass
        return "the writer process failed"

    def event(self, b: int | None, time_s: float, tick: int, kind: str, message: str) -> None:
        self._events.append((b, time_s, tick, kind, message))  # kept for a recovery
        if not self._send(("event", b, time_s, tick, kind, message)):
            self._unsent.append((b, time_s, tick, kind, message))  # for salvage()

    def drain_if_due(self) -> None:
        """Nothing to do: the child writes on its own clock."""

    def drain_now(self) -> None:
        """Nothing to do: the child writes on its own clock."""

    def make_room(self, row: int, timeout_s: float) -> bool:
        """For a loop that is not real time: wait until the child has flushed enough rows for
        ``row`` to fit in the ring. False if it fails or does not within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while self.buffer.room() <= row and self.error is None and time.monotonic() < deadline:
            time.sleep(0.001)
        return self.error is None and self.buffer.room() > row

    def salvage(self, reason: str) -> list[str]:
        """After a failed write: the child closes each file ``aborted`` with the rows of its last
        good flush (:meth:`BackgroundWriter.salvage`); returns the files it could not close so.
        If the child is gone, the rows are written from the shared memory here."""
        if self._done:
            return []
        self._done = True
        reply = self._request(("salvage", reason, list(self._unsent)))
        if reply is not None and isinstance(reply[1], list):
            return [str(x) for x in reply[1]]
        try:
            self._recover([(STATUS_ABORTED, reason)] * len(self.paths), self._error or "the writer process ended")
        except ExoError as err:
            return [str(err)]
        return []

    def set_group_attrs(self, b: int, group: str, attrs: Mapping[str, Any]) -> None:
        self._pending_attrs.append((b, group, dict(attrs)))
        self._send(("group_attrs", b, group, dict(attrs)))

    def _send(self, msg: tuple[Any, ...]) -> bool:
        """Send ``msg`` to the child unless it has failed; whether it was sent."""
        if self._error is None:
            try:
                self._conn.send(msg)
                return True
            except (BrokenPipeError, OSError):
                self._error = "the writer process ended"
        return False

    def _at_exit(self) -> None:
        if not self._done:
            self._conn.close()

    # --- after the loop ---------------------------------------------------------------------
    def finish(self, statuses: Sequence[tuple[str, str]]) -> None:
        """Let the child write what is left and close each file with its status; if the child
        is gone, write the missing rows from the shared memory here and close the files."""
        if self._done:
            return
        self._done = True
        reply = self._request(("finish", list(statuses)))
        if reply is not None and reply[1] is None:
            # the child wrote every row and closed the files, even if it had been slow to flush
            # (the "hung" error): nothing to recover, and the closed files cannot be reopened
            return
        cause = self._error or (reply[1] if reply is not None else "the writer process did not answer")
        self._recover(statuses, str(cause))

    def abandon(self) -> None:
        """Close the files without setting a status (they stay ``running``). If the child failed
        or died, write the rows it missed from the shared memory and close the files ``aborted``."""
        if self._done:
            return
        self._done = True
        reply = self._request(("abandon",))
        if reply is None or self._error is not None:
            cause = self._error or "the writer process ended"
            self._recover([(STATUS_ABORTED, "")] * len(self.paths), cause)

    def _request(self, msg: tuple[Any, ...]) -> tuple[Any, ...] | None:
        """Send ``msg``, wait for the child's ``done`` and for it to end; None if it never came."""
        atexit.unregister(self._at_exit)
        if self._state[_ERROR] and self._error is None:
            self._error = self._receive_error()
        reply: tuple[Any, ...] | None = None
        if self._proc.is_alive():
            try:
                self._conn.send(msg)
                deadline = time.monotonic() + FINISH_TIMEOUT_S
                while reply is None and time.monotonic() < deadline:
                    if self._conn.poll(0.1):
                        got = self._conn.recv()
                        if got[0] == "done":
                            reply = got
                        elif got[0] == "error":
                            self._error = str(got[1])
                    elif not self._proc.is_alive():
                        break
            except (EOFError, BrokenPipeError, OSError):
                pass
        self._proc.join(5.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(5.0)
        self._conn.close()
        return reply

    def _recover(self, statuses: Sequence[tuple[str, str]], cause: str) -> None:
        """The child died: append the rows it had not written, the events and attributes, and
        close every file ``aborted``. A file that cannot be reopened is reported, not hidden."""
        note = f"the writer process failed ({cause}); the control process wrote the remaining rows"
        broken: list[str] = []
        for b, path in enumerate(self.paths):
            try:
                self._recover_one(b, path, statuses[b], note)
            except Exception as err:
                broken.append(f"{path} ({err})")
        if broken:
            raise ExoError(
                f"writing the trial files failed ({cause}); these could not be repaired: " + "; ".join(broken)
            )

    def _recover_one(self, b: int, path: Path, status: tuple[str, str], note: str) -> None:
        w = TrialWriter.reopen(path, fsync=self.fsync)
        try:
            stop = self.buffer.stop_at(b)
            if stop > w.rows:
                w.append(self.buffer.rows(b, w.rows, stop))
            written = set(w.event_rows())
            events = [
                (t, k, kind, msg)
                for (eb, t, k, kind, msg) in self._events
                if (eb is None or eb == b) and stored_event((t, k, kind, msg)) not in written
            ]
            w.add_events([*events, (self.buffer.time_at(b, stop - 1), stop, "error", note[:200])])
            for ab, group, attrs in self._pending_attrs:
                if ab == b:
                    w.set_group_attrs(group, attrs)
            w.close(STATUS_ABORTED, status[1] if status[0] == STATUS_ABORTED and status[1] else note)
        finally:
            w.abandon()
