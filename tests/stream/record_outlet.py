"""A stand-in EMG amplifier for the recording tests and benchmarks/bench_lsl_record.py: an LSL
outlet, in a process of its own, publishing C float32 channels at RATE Hz, each sample stamped
on this process's LSL clock (``t_start + k / rate``: regular, as an amplifier's own clock).
Channel 0 is the sample's index k, so a recording tells exactly which samples it holds; the
others carry noise. Run under ``unshare --time --monotonic D`` its clock reads D s more than the
machine's: a known clock offset that ``time_correction()`` measures like a second computer's.

Prints ``start T_START`` once the outlet exists, then runs for ``--seconds`` (or until killed;
``--die-after S`` ends the process abruptly, as a pulled cable or a crashed driver would).

usage: python record_outlet.py NAME [--type EMG] [--channels 8] [--rate 2000] [--seconds 30]
                               [--labels A,B,...] [--unit V] [--die-after S]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import pylsl


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("name")
    ap.add_argument("--type", default="EMG")
    ap.add_argument("--channels", type=int, default=8)
    ap.add_argument("--rate", type=float, default=2000.0)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--labels", default="")
    ap.add_argument("--unit", default="V")
    ap.add_argument("--die-after", type=float, default=None)
    a = ap.parse_args()
    labels = a.labels.split(",") if a.labels else []
    labels = ["index", *labels][: a.channels]
    labels += [f"X{j}" for j in range(len(labels), a.channels)]
    info = pylsl.StreamInfo(a.name, a.type, a.channels, a.rate, pylsl.cf_float32, f"{a.name}-amp")
    chans = info.desc().append_child("channels")
    for lab in labels:
        c = chans.append_child("channel")
        c.append_child_value("label", lab)
        c.append_child_value("unit", a.unit)
        c.append_child_value("type", a.type)
    outlet = pylsl.StreamOutlet(info, chunk_size=0, max_buffered=60)
    rng = np.random.default_rng(1)
    t_start = pylsl.local_clock()
    print(f"start {t_start!r}", flush=True)
    sent = 0
    while True:
        now = pylsl.local_clock() - t_start
        if now >= a.seconds:
            break
        if a.die_after is not None and now >= a.die_after:
            os._exit(3)  # no goodbye to the inlets
        due = int(now * a.rate)
        if due > sent:
            k = np.arange(sent, due)
            block = rng.normal(0.0, 5e-5, size=(k.size, a.channels)).astype(np.float32)
            block[:, 0] = k
            outlet.push_chunk(block, (t_start + k / a.rate).tolist())
            sent = due
        time.sleep(0.002)
    print(f"sent {sent}", flush=True)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
