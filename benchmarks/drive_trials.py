"""A closed-loop trial per drive protocol against its emulator in another process (design/drives.md).

For each protocol (exo-rig-v1 twice: its A/A spread), ``exo emulate-rig --drive P`` runs in one
process and ``exo run-trial PROTOCOL --plant rig --cycles N`` in another, on the ``exo_unix`` bus
and the emulator's pseudo-terminal, the same plant and seed inside every emulator; then
``exo analyze`` reads each file. Prints per protocol: the file's status, the mean loop rate,
the force-tracking RMSE inside the cycles and its ratio to exo-rig-v1's, the late ticks, and the
file's drive attributes.

The timeouts are relaxed (drive 0.1 s, IMU 0.2 s, heartbeat consumer 0.2 s, watchdogs 0.2 s)
unless ``--design-timeouts``: a shared machine that stalls for tens of ms would stop a 10-cycle
trial for what the timeouts are there to catch, which the fault tests measure.

    python benchmarks/drive_trials.py --cycles 10
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "rig"))
EXO = [sys.executable, "-c", "from exo_cli.cli.main import main; main()"]


def rig_text(protocol: str, channel: str, imu: Path, design: bool) -> str:
    from drive_harness import NODE_ID, ODRIVE_NODE

    from exo_cli.rig.emulators.cia402 import NEWTON_PER_UNIT, POSITION_PER_RAD, RATED_CURRENT_A, eds_path
    from exo_cli.rig.emulators.odrive import amplifier_dbc

    lim = "" if design else "drive_timeout_s = 0.1\nimu_timeout_s = 0.2\n"
    text = f'[can]\ninterface = "exo_unix"\nchannel = "{channel}"\n\n[imu]\nport = "{imu}"\n\n'
    text += f"[limits]\n{lim}startup_timeout_s = 5.0\n\n"
    hb = "0.020" if design else "0.2"
    if protocol == "cia402":
        text += (
            f'[drive]\nprotocol = "cia402"\n\n[drive.cia402]\nnode_id = {NODE_ID}\neds = "{eds_path()}"\n'
            f"current_per_a = {1000.0 / RATED_CURRENT_A!r}\nposition_per_rad = {POSITION_PER_RAD!r}\n"
            f"heartbeat_timeout_s = {hb}\n\n"
            f'[load_cell]\nsource = "cia402"\nobject = "0x2100:1"\nnewton_per_unit = {NEWTON_PER_UNIT!r}\n'
        )
    elif protocol == "odrive-cansimple":
        text += (
            f'[drive]\nprotocol = "odrive-cansimple"\n\n[drive.odrive]\nnode_id = {ODRIVE_NODE}\n'
            f"heartbeat_timeout_s = {'0.010' if design else '0.2'}\n\n"
            f'[load_cell]\nsource = "can"\ndbc = "{amplifier_dbc()}"\nmessage = "LoadCell"\nsignal = "Force"\n'
        )
    return text


def run_one(
    protocol: str, proto: Path, folder: Path, cycles: int, seed: int, design: bool, emulator_priority: int = 0
) -> dict[str, Any]:
    from exo_cli.trial.reader import load_trial

    channel = f"trial-{uuid.uuid4().hex[:8]}"
    imu = folder / f"imu-{channel}"
    rig = folder / f"rig-{channel}.toml"
    rig.write_text(rig_text(protocol, channel, imu, design))
    # the emulator stands in for the drive's own firmware: --emulator-priority N runs it at
    # SCHED_FIFO N (chrt, util-linux), as a drive's processor is not preempted by the host's tasks
    chrt = ["chrt", "-f", str(emulator_priority)] if emulator_priority > 0 else []
    emu_cmd = [*chrt, *EXO, "emulate-rig", "--rig", str(rig), "-p", str(proto), "-s", "S1", "--seed", str(seed)]
    emu_cmd += ["--imu-link", str(imu), "--drive", protocol]
    if not design:
        emu_cmd += ["--watchdog-ms", "200"]
    emu = subprocess.Popen(emu_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert emu.stdout is not None
        t0 = time.monotonic()
        for line in emu.stdout:
            if line.startswith("waiting for") or time.monotonic() - t0 > 120:
                break
        out = folder / f"out-{protocol}-{channel}"
        t = time.monotonic()
        more = ["--cycles", str(cycles), "-o", str(out)]
        res = subprocess.run(
            [*EXO, "run-trial", str(proto), "--plant", "rig", "--rig", str(rig), "-s", "S1", "-q", *more],
            capture_output=True,
            text=True,
        )
        wall = time.monotonic() - t
    finally:
        emu.terminate()
        try:
            emu.wait(10)
        except subprocess.TimeoutExpired:
            emu.kill()
    files = sorted(out.glob("*.h5"))
    if not files:
        return {
            "protocol": protocol,
            "status": f"no file (exit {res.returncode}: {res.stdout[-300:]}{res.stderr[-300:]})",
        }
    trial = load_trial(files[0])
    s = trial.signals
    inside = s["cycle"] >= 0
    err = s["force"][inside] - s["force_ref"][inside]
    err = err[np.isfinite(err)]
    rmse = float(np.sqrt(np.mean(err**2))) if err.size else float("nan")  # no cycle reached: no RMSE
    period = trial.timing["period"] if trial.timing is not None else None
    rate = float(1.0 / np.mean(period[1:])) if period is not None and len(period) > 2 else float("nan")
    late = trial.timing_attrs.get("late_ticks", -1) if trial.timing_attrs else -1
    an = subprocess.run([*EXO, "analyze", str(files[0])], capture_output=True, text=True)
    return {
        "protocol": protocol,
        "status": str(trial.status),
        "reason": str(trial.attrs.get("abort_reason", "")),
        "samples": int(trial.n_samples),
        "rate_hz": rate,
        "rmse_n": rmse,
        "late_ticks": int(late),
        "wall_s": wall,
        "analyze_exit": an.returncode,
        "analyze_head": an.stdout.strip().splitlines()[:1],
        "drive_protocol": str(trial.attrs.get("drive_protocol", "")),
        "drive_identity": json.loads(str(trial.attrs.get("drive_identity", "{}"))),
        "file": str(files[0]),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--design-timeouts", action="store_true", help="rig-interface.md's timeouts, not relaxed ones")
    ap.add_argument(
        "--emulator-priority", type=int, default=0, help="run the emulator at SCHED_FIFO N (chrt; 0: normal)"
    )
    ap.add_argument("--protocols", default="exo-rig-v1,cia402,odrive-cansimple,exo-rig-v1")
    args = ap.parse_args()
    from rig_harness import RELAXED_TRIAL_SAFETY, write_protocol

    folder = Path(tempfile.mkdtemp(prefix="drive-trials-"))
    safety = {} if args.design_timeouts else RELAXED_TRIAL_SAFETY
    proto = write_protocol(folder / "stoop.toml", timing={}, safety=safety)
    rows = [
        run_one(p, proto, folder, args.cycles, args.seed, args.design_timeouts, args.emulator_priority)
        for p in args.protocols.split(",")
    ]
    v1 = [r["rmse_n"] for r in rows if r["protocol"] == "exo-rig-v1" and r.get("status") == "complete"]
    ref = float(np.mean(v1)) if v1 else float("nan")  # the mean of the complete exo-rig-v1 runs
    print(f"{args.cycles}-cycle trials, seed {args.seed}, emulator in another process (exo_unix); files in {folder}")
    head = f"{'protocol':18} {'status':9} {'samples':>8} {'rate Hz':>8} {'RMSE N':>7} {'/v1':>5} {'late':>5}"
    print(head + f" {'analyze':>7}  identity")
    for r in rows:
        if "rmse_n" not in r:
            print(f"{r['protocol']:18} {r['status']}")
            continue
        ident = {k: v for k, v in r["drive_identity"].items() if k not in ("eds", "dbc", "eds_sha256", "dbc_sha256")}
        print(
            f"{r['protocol']:18} {r['status']:9} {r['samples']:8d} {r['rate_hz']:8.1f} {r['rmse_n']:7.2f} "
            f"{r['rmse_n'] / ref:5.2f} {r['late_ticks']:5d} {r['analyze_exit']:7d}  {ident}"
            + (f"  ({r['reason']})" if r["reason"] else "")
        )


if __name__ == "__main__":
    main()
