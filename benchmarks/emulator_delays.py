"""The delays an emulated rig really produces, end to end, against the simulated plant's.

Usage: ``python benchmarks/emulator_delays.py RIG.h5 SIM.h5 [RIG.h5 SIM.h5 ...]``, each pair
recorded with the same protocol and the same configured ``drive.can_delay_s`` /
``drive.sensor_delay_s``: RIG through ``exo emulate-rig`` + ``exo run-trial --plant rig``, SIM
with ``exo run-trial`` on the simulated plant.

For each file, in windows of ``WINDOW_S`` of velocity mode:

* command to effect: the lag (ticks, parabolic sub-tick peak) of the cross-correlation of the
  tick-to-tick differences of ``/signals/velocity_ref`` and ``/signals/motor_velocity``, i.e.
  the round trip plus the velocity loop's own lag; the loop is the same in both files, so the
  rig's lag less the simulated plant's is the emulated link's round trip less the configured one;
* the split of the round trip between the command and the sensor side is not told by a file
  (only the sum is: what ``exo identify`` finds too; a lag of the drive's signals behind the
  IMU's, tried through the trunk and motor velocities, is swamped by the force loop's and the
  IMU's own lags). ``tests/rig/test_rig_emulator_delays.py`` checks the split tick by tick.

The simulated file is cut to the rig file's length (an aborted rig trial: the same span of the
protocol). Medians over the windows are printed, rig less simulated plant, in ticks and ms, and the round
trip ``exo identify`` finds in each file (its velocity-loop fit, over the stoop cycles in it), with the
host's median compute time (``/timing/compute``: from the start of the tick to the send) and the
load average. Depends on the wall clock (the rig file): a benchmark, not a test.
"""

from __future__ import annotations

import os
import sys
from dataclasses import replace

import h5py
import numpy as np

WINDOW_S = 1.0
MAX_LAG_TICKS = 20


def _peak_lag(a: np.ndarray, b: np.ndarray, max_lag: int) -> float:
    """The lag (samples, sub-sample) at which ``b`` best matches ``a`` delayed: b[k] ~ a[k - lag]."""
    a = a - a.mean()
    b = b - b.mean()
    n = len(a)
    lags = np.arange(-max_lag, max_lag + 1)
    c = np.array([np.dot(a[max_lag : n - max_lag], b[max_lag + lag : n - max_lag + lag]) for lag in lags])
    i = int(np.argmax(c))
    if 0 < i < len(c) - 1:
        y0, y1, y2 = c[i - 1], c[i], c[i + 1]
        den = y0 - 2 * y1 + y2
        off = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    else:
        off = 0.0
    return float(lags[i] + off)


def lags(path: str, limit: int | None = None) -> dict[str, float]:
    """Median lags of one file over its first ``limit`` samples (all if None)."""
    with h5py.File(path, "r") as f:
        s = f["signals"]
        vref = np.asarray(s["velocity_ref"][:limit], dtype=float)
        vel = np.asarray(s["motor_velocity"][:limit], dtype=float)
        mode = np.asarray(s["drive_mode"][:limit])
        t = np.asarray(s["time"][:limit], dtype=float)
        compute = np.asarray(f["timing/compute"][:], dtype=float) if "timing/compute" in f else np.full(1, np.nan)
    rate = 1.0 / float(np.median(np.diff(t)))
    w = int(round(WINDOW_S * rate))
    dref, dvel = np.diff(vref), np.diff(vel)
    cmd = []
    for k in range(0, len(dref) - w, w):
        if not np.all(mode[k : k + w + 1] == 1) or np.std(dref[k : k + w]) == 0:
            continue
        cmd.append(_peak_lag(dref[k : k + w], dvel[k : k + w], MAX_LAG_TICKS))
    return {
        "rate_hz": rate,
        "command_lag_ticks": float(np.median(cmd)) if cmd else float("nan"),
        "command_windows": float(len(cmd)),
        "compute_ms": 1e3 * float(np.median(compute)),
    }


def identified_round_trip_s(path: str, limit: int | None = None) -> float:
    """``exo identify``'s own estimate (``exo_cli.twin.identify.velocity_loop``: the drive's PI on
    the rotor inertia, then a delay, least squares) over the stoop cycles in the file's first
    ``limit`` samples."""
    from exo_cli.twin.identify import velocity_loop
    from exo_cli.twin.replay import load_recording

    rec = load_recording(path)
    if limit is not None:
        rec = replace(rec, signals={k: v[:limit] for k, v in rec.signals.items()})
    cyc = np.asarray(rec.signals["cycle"])
    cycles = [int(c) for c in np.unique(cyc[cyc >= 0])]
    if not cycles:
        return float("nan")
    return velocity_loop(rec, cycles)[0]


def main(argv: list[str]) -> int:
    if len(argv) < 2 or len(argv) % 2:
        print(__doc__)
        return 2
    print(f"load average {os.getloadavg()[0]:.2f} (2 cores, shared): the rig files' conditions are their own")
    print(
        f"{'pair':>4} {'cmd rig':>8} {'cmd sim':>8} {'d ticks':>8} {'d ms':>7} {'compute ms':>10}"
        f" {'id rig ms':>9} {'id sim ms':>9} {'id d ms':>7}"
    )
    for i in range(0, len(argv), 2):
        with h5py.File(argv[i], "r") as f:
            n = len(f["signals/time"])
        r, s = lags(argv[i]), lags(argv[i + 1], n)  # the same span of the protocol in both
        tick_ms = 1e3 / r["rate_hz"]
        d = r["command_lag_ticks"] - s["command_lag_ticks"]
        idr, ids = identified_round_trip_s(argv[i]), identified_round_trip_s(argv[i + 1], n)
        print(
            f"{i // 2:>4} {r['command_lag_ticks']:8.3f} {s['command_lag_ticks']:8.3f} {d:8.3f} {d * tick_ms:7.3f}"
            f" {r['compute_ms']:10.3f} {1e3 * idr:9.3f} {1e3 * ids:9.3f} {1e3 * (idr - ids):7.3f}"
            f"   ({argv[i]}, {n} samples, {int(r['command_windows'])} windows)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
