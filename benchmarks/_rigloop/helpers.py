"""The benchmark's helper processes: the LSL receivers (one trial's inlet; a receiver for a
whole toggled trial) and the CPU-load sampler, and how they are started and stopped."""

from __future__ import annotations

import contextlib
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _rigloop.common import ENTRY, off_loop_cpu

RECEIVER_GAP_S = 1.0  #: the receiver takes an outlet for gone after this long without a sample


def serve_inlet(name: str) -> int:
    """A receiver in its own process (LabRecorder's part): every sample of ``name`` until the
    stream ends; prints how many arrived."""
    from exo_cli.stream.clock import import_pylsl

    off_loop_cpu()  # before pylsl starts its threads: they inherit the affinity
    pylsl = import_pylsl()
    found = pylsl.resolve_byprop("name", name, timeout=60)
    if not found:
        print("inlet: no stream", flush=True)
        return 1
    inlet = pylsl.StreamInlet(found[0], max_buflen=60, recover=False)
    inlet.open_stream(timeout=10)
    n = 0
    try:  # pulls that do not wait: pylsl drops what a pull had gathered when the outlet goes away
        while True:
            _, ts = inlet.pull_chunk(timeout=0.0, max_samples=100_000)
            n += len(ts)
            if not ts:
                time.sleep(0.02)
    except pylsl.util.LostError:
        pass
    print(f"inlet: {n} samples received", flush=True)
    return 0


def serve_receiver(name: str) -> int:
    """A receiver for the whole run (LabRecorder's part): whenever a stream ``name`` is there,
    every sample of it; between, it looks for one again. Ends when its stdin closes, printing how
    many samples from how many outlets, and its CPU time."""
    import threading

    from exo_cli.stream.clock import import_pylsl

    off_loop_cpu()  # before pylsl starts its threads: they inherit the affinity
    pylsl = import_pylsl()
    stop = threading.Event()

    def wait_stdin() -> None:
        sys.stdin.read()
        stop.set()

    threading.Thread(target=wait_stdin, daemon=True).start()
    n = outlets = 0
    lags: list[float] = []  #: from an outlet's creation (its info's created_at) to its first sample here
    while not stop.is_set():
        found = pylsl.resolve_byprop("name", name, timeout=1.0)
        if not found:
            continue
        inlet = pylsl.StreamInlet(found[0], max_buflen=60, recover=False)
        try:
            inlet.open_stream(timeout=5)
            outlets += 1
            last = time.monotonic()
            first = True
            # an outlet that is gone: liblsl tries to reconnect instead of raising LostError, so
            # a second without samples (an open outlet pushes every 0.1 s) means it is gone
            while not stop.is_set() and time.monotonic() - last < RECEIVER_GAP_S:
                _, ts = inlet.pull_chunk(timeout=0.0, max_samples=10_000)
                if ts:
                    if first:
                        lags.append(pylsl.local_clock() - found[0].created_at())
                        first = False
                    n += len(ts)
                    last = time.monotonic()
                else:
                    time.sleep(0.02)
        except (pylsl.util.LostError, pylsl.util.TimeoutError):
            pass
        finally:
            del inlet
    lag = f", first sample {np.median(lags):.2f} s (median) after the outlet opened" if lags else ""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    print(f"receiver: {n} samples from {outlets} outlets{lag}, {ru.ru_utime + ru.ru_stime:.1f} s CPU", flush=True)
    return 0


def proc_jiffies(pid: int) -> int:
    """utime + stime of process ``pid`` (every thread of it, clock ticks); 0 if it is gone."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return 0
    return int(f[11]) + int(f[12])


def writer_pid(parent: int) -> int:
    """The trial writer process among ``parent``'s children (multiprocessing spawn); 0 if none."""
    kids: list[int] = []
    with contextlib.suppress(OSError):
        for t in os.listdir(f"/proc/{parent}/task"):
            with contextlib.suppress(OSError):
                kids += [int(c) for c in Path(f"/proc/{parent}/task/{t}/children").read_text().split()]
    for pid in kids:
        with contextlib.suppress(OSError):
            if b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes():
                return pid
    return 0


def serve_load(watch: str) -> int:
    """Samples the machine's CPU counters (/proc/stat, every CPU) and the CPU time of the loop's
    process, the trial writer process and the receiver (``watch``: "loop pid,receiver pid") every
    0.25 s until stdin closes, then prints them as JSON: rows of (time.perf_counter s, busy
    jiffies, all jiffies, the three processes' jiffies)."""
    import threading

    off_loop_cpu()
    loop_pid, receiver_pid = (int(x) for x in watch.split(","))
    stop = threading.Event()

    def wait_stdin() -> None:
        sys.stdin.read()
        stop.set()

    threading.Thread(target=wait_stdin, daemon=True).start()
    rows = []
    writer = 0
    while not stop.wait(0.25):
        f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
        idle = f[3] + (f[4] if len(f) > 4 else 0)  # idle + iowait
        writer = writer if writer and Path(f"/proc/{writer}").exists() else writer_pid(loop_pid)
        procs = [proc_jiffies(p) if p else 0 for p in (loop_pid, writer, receiver_pid)]
        rows.append((time.perf_counter(), sum(f) - idle, sum(f), *procs))
    print(json.dumps(rows), flush=True)
    return 0


def helper(args: list[str]) -> subprocess.Popen[str]:
    """This benchmark in a child process (``--serve-receiver`` / ``--serve-load``), its stdin the
    stop signal, its stderr kept in a file (liblsl logs every outlet that goes away)."""
    err = tempfile.TemporaryFile("w+")  # noqa: SIM115 (closed in stop_helper)
    proc = subprocess.Popen(
        [sys.executable, str(ENTRY), *args], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, text=True
    )
    proc.stderr_file = err  # type: ignore[attr-defined]
    return proc


def stop_helper(proc: subprocess.Popen[str]) -> str:
    """Stop a helper; its output. Its stderr is printed, but for liblsl's lines about an outlet gone."""
    assert proc.stdin is not None and proc.stdout is not None
    proc.stdin.close()
    try:
        out = proc.stdout.read()
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        out = ""
    err = proc.stderr_file  # type: ignore[attr-defined]
    err.seek(0)
    for line in err.read().splitlines():
        if line.strip() and "Stream transmission broke off" not in line:
            print("  " + line, file=sys.stderr)
    err.close()
    return out.strip()
