"""A writer killed inside a flush, at chosen writes: strace kills the writing process at its N-th
``pwrite64`` (``-e inject=pwrite64:signal=SIGKILL:when=N``), N spread over the first flush that
writes samples (it used to create every dataset's chunk index, and a kill there left a file
that opened but did not read: "addr overflow", in 24 of its 24 writes) and over the flush where
the chunk indexes first split (a kill there left datasets of unequal length, refused). Each
killed file must read with :func:`load_trial` and hold exactly the rows of a complete flush,
equal to the same file written without a kill. Needs strace (``.ci/run`` installs it) and
Linux; skipped elsewhere."""

from __future__ import annotations

import itertools
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from exo_cli.trial.reader import load_trial

BLOCK_ROWS = 2500
BLOCKS = 30  # 75 000 rows: the 1024-row chunks' index nodes (64 entries) split near row 65 536

WRITER = """
import sys
from pathlib import Path
import numpy as np
from exo_cli.trial.schema import SIGNALS, TRUTH
from exo_cli.trial.writer import AS_WRITTEN, STORAGE, TrialWriter

out, blocks, rows = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
storage = {"as_written": AS_WRITTEN, "running": STORAGE}[sys.argv[4]]
attrs = {
    "software_version": "test", "created_utc": "2026-01-01T00:00:00Z", "plant": "sim", "subject": "S1",
    "load_kg": 15.0, "control_mode": "closed-loop", "rate_hz": 1000.0, "protocol_toml": "", "config_json": "{}",
    "seed": 0,
}
w = TrialWriter(out, attrs, truth=True, timing=False, storage=storage)
for b in range(blocks):
    k = np.arange(b * rows, (b + 1) * rows)
    sig = {c.name: (np.sin(k * 1e-3 + i) * 100).astype(c.dtype) for i, c in enumerate(SIGNALS)}
    sig["time"] = k * 1e-3
    tru = {c.name: (np.cos(k * 1e-3 + i) * 100).astype(c.dtype) for i, c in enumerate(TRUTH)}
    w.append({"signals": sig, "truth": tru})
    w.flush()
w.close("complete")
"""


def _write(out: Path, storage: str, kill_at: int | None = None, trace: Path | None = None) -> int:
    cmd = [sys.executable, "-c", WRITER, str(out), str(BLOCKS), str(BLOCK_ROWS), storage]
    strace = ["strace", "-f", "-qq", "-e", "trace=pwrite64"]
    if trace is not None:
        cmd = [*strace, "-o", str(trace), *cmd]
    elif kill_at is not None:
        cmd = [*strace, "-o", "/dev/null", "-e", f"inject=pwrite64:signal=SIGKILL:when={kill_at}", *cmd]
    return subprocess.run(cmd, capture_output=True, timeout=120).returncode


def _flushes(trace: Path) -> list[tuple[int, int]]:
    """(first, last) pwrite64 number of each flush: the writes up to and including each write
    of the superblock (offset 0, the HDF5 signature), which HDF5 writes last in a flush."""
    calls = [line for line in trace.read_text().splitlines() if "pwrite64(" in line]
    ends = [i + 1 for i, line in enumerate(calls) if '"\\211HDF' in line]
    return list(itertools.pairwise(ends))


@pytest.mark.skipif(shutil.which("strace") is None or sys.platform != "linux", reason="needs strace on Linux")
@pytest.mark.parametrize("storage", ["as_written", "running"])  # the simulated plant's; the rig's
def test_a_kill_inside_a_flush_leaves_the_rows_of_the_last_flush(tmp_path: Path, storage: str) -> None:
    probe = subprocess.run(["strace", "-f", "-qq", "-o", "/dev/null", "true"], capture_output=True, timeout=30)
    if probe.returncode != 0:
        pytest.skip(f"strace cannot trace a process here: {probe.stderr.decode().strip()[:120]}")
    ref = tmp_path / "ref.h5"
    assert _write(ref, storage, trace=tmp_path / "trace.txt") == 0, "the writer failed without a kill"
    full = load_trial(ref)
    flushes = _flushes(tmp_path / "trace.txt")
    assert len(flushes) >= BLOCKS, flushes
    # the flush after creation (the first rows, 2048 of them in whole chunks) and the longest
    # one among the later ones (the index nodes' split)
    first = flushes[1]
    split = max(flushes[2:BLOCKS], key=lambda f: f[1] - f[0])
    assert split[1] - split[0] > first[1] - first[0] - 10  # it writes new index nodes
    kills = [int(k) for lo, hi in (first, split) for k in np.linspace(lo + 1, hi - 1, 4)]
    for n in kills:
        out = tmp_path / f"kill{n}.h5"
        _write(out, storage, kill_at=n)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a cut is reported as a warning: allowed
            trial = load_trial(out)
        assert trial.status == "running", n
        rows = trial.n_samples
        assert rows <= full.n_samples, (n, rows)
        for group, data in (("signals", trial.signals), ("truth", trial.truth or {})):
            whole = full.signals if group == "signals" else (full.truth or {})
            for k, v in data.items():
                np.testing.assert_array_equal(v, whole[k][:rows], err_msg=f"kill at write {n}: /{group}/{k}")
