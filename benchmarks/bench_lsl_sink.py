"""Benchmark: what the LSL outlet adds to the trial writer's work (it runs where the writer runs:
the rig's writer process, never the control loop).

The same drains as a 1 kHz trial flushed every 0.1 s (100 rows of /signals each): the writer's
own work (``TrialWriter.append`` + ``flush`` of a rig file, the baseline) against the outlet's
(``LslSink.rows``: phase markers, the chunk with per-sample stamps), in the same run, with a
receiver pulling every sample in another process. Figures per drain and as a ratio. Not a test.

Usage: ``python benchmarks/bench_lsl_sink.py [--drains 600]``
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drains", type=int, default=600)
    args = ap.parse_args()
    os.environ.setdefault("LSLAPICFG", str(ROOT / "tests" / "stream" / "lsl_api_local.cfg"))
    from exo_cli.protocol import load_protocol
    from exo_cli.stream.clock import TimeBase
    from exo_cli.stream.lsl import LslSink, stream_spec
    from exo_cli.trial.schema import SIGNAL_NAMES, SIGNALS
    from exo_cli.trial.writer import SampleBuffer, TrialWriter

    proto = load_protocol(ROOT / "protocols" / "stoop-8s.toml", overrides={"name": f"benchsink{os.getpid()}"})
    subj = proto.subject("S1")
    n = args.drains * 100
    buf = SampleBuffer.allocate(1, n, ["signals", "timing"])
    t = np.arange(n) / 1000.0
    sig = buf.data["signals"][0]
    sig[:, SIGNAL_NAMES.index("time")] = t
    sig[:, SIGNAL_NAMES.index("cycle")] = np.where(t > 2, (t - 2) // 8, -1)
    sig[:, SIGNAL_NAMES.index("phase")] = np.where(t > 2, ((t - 2) % 8) >= 4, -1)
    sig[:, SIGNAL_NAMES.index("force")] = np.random.default_rng(0).normal(100, 5, n)
    tb = TimeBase()
    tb.mark_start(time.perf_counter_ns())
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "t.h5"
        spec = stream_spec(proto, [subj], [path], "bench", "rig", proto.body.safety, 1, tb, wait_s=20.0)
        receiver = subprocess.Popen(
            [sys.executable, str(ROOT / "benchmarks" / "bench_rig_loop.py"), "--serve-inlet", spec.trials[0].name],
            stdout=subprocess.PIPE,
            text=True,
        )
        sink = LslSink(spec)  # waits for the receiver
        w = TrialWriter(path, {"subject": "S1"}, truth=False, timing=True)
        file_s, sink_s = np.zeros(args.drains), np.zeros(args.drains)
        for i in range(args.drains):
            rows = buf.rows(0, i * 100, (i + 1) * 100)
            a = time.perf_counter()
            w.append(rows)
            w.flush()
            b = time.perf_counter()
            sink.rows(0, rows["signals"], [])
            c = time.perf_counter()
            file_s[i], sink_s[i] = b - a, c - b
        sink.close([("complete", "")])
        w.close("complete")
        receiver.wait(timeout=60)
        assert receiver.stdout is not None
        got = receiver.stdout.read().strip()
    print(f"bench_lsl_sink: {args.drains} drains of 100 rows ({len(SIGNALS)} channels), {os.cpu_count()} CPUs")
    for name, x in (("file (append + flush)", file_s), ("LSL outlet", sink_s)):
        print(
            f"  {name:22s} median {np.median(x) * 1e6:8.0f} us  p99 {np.percentile(x, 99) * 1e6:8.0f} us  "
            f"total {x.sum():.3f} s"
        )
    ratio_median = np.median(sink_s) / np.median(file_s)
    print(f"  outlet / file: median {ratio_median:.2f}x, total {sink_s.sum() / file_s.sum():.2f}x")
    print(f"  {got} (of {n} pushed)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
