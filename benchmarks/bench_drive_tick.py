"""Tick cost of each drive protocol's link (design/drives.md): encode, send, receive, decode.

Per protocol, the host side is the toolkit's own link (``exo_cli.rig.drives``), set up as for a
trial, on the ``exo_unix`` bus to a responder in another process that answers each tick's
command at once with that protocol's reply frames (exo-rig-v1: DriveStatus + DriveSensors to a
DriveCommand; CiA 402: three TPDOs to the SYNC after RPDO1; ODrive: Get_Encoder_Estimates +
Get_Iq + the amplifier's load-cell frame to Set_Input_Vel). Each tick, paced at 1 kHz:

* encode: the command's bytes (the link's own encoder, called once more and timed alone);
* send: ``link.send`` less the encode (the system calls: 1 frame for exo-rig-v1 and ODrive, RPDO +
  SYNC for CiA 402, and the host's heartbeat every 10 ms);
* receive / decode: the tick's drain, ``bus.recv(0)`` and the link's frame handler timed apart.

The protocols run in alternated blocks of ticks in one run (exo-rig-v1 twice: its A/A spread is
the noise floor), and CiA 402 also through ``canopen``'s own PDO path (``PdoMap`` variables set
and ``transmit``, ``SyncProducer.transmit``; TPDOs through ``Network.notify``) for comparison.
Prints medians and p99 in microseconds and each protocol's ratio to exo-rig-v1.

    python benchmarks/bench_drive_tick.py --ticks 3000 --blocks 4
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing as mp
import struct
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
NODE, ODRIVE_NODE = 1, 3


def responder(channel: str, stop: Any, ready: Any) -> None:
    """The other end: answers each protocol's command with its reply frames, at once."""
    import can

    bus = can.Bus(interface="exo_unix", channel=channel)
    M = can.Message
    st = M(arbitration_id=0x281, data=struct.pack("<ihBB", 1000, 100, 1, 0), is_extended_id=False)
    se = M(arbitration_id=0x282, data=struct.pack("<ii", 5000, 100), is_extended_id=False)
    tp = [
        M(arbitration_id=0x181, data=struct.pack("<Hi", 0x0237, 100), is_extended_id=False),
        M(arbitration_id=0x281, data=struct.pack("<ih", 1000, 50), is_extended_id=False),
        M(arbitration_id=0x381, data=struct.pack("<i", 5000), is_extended_id=False),
    ]
    hb = M(arbitration_id=0x701, data=b"\x05", is_extended_id=False)
    base = ODRIVE_NODE << 5
    enc = M(arbitration_id=base | 0x09, data=struct.pack("<ff", 1.0, 0.5), is_extended_id=False)
    iq = M(arbitration_id=base | 0x14, data=struct.pack("<ff", 0.2, 0.2), is_extended_id=False)
    ohb = M(arbitration_id=base | 0x01, data=struct.pack("<IBBBx", 0, 8, 0, 0), is_extended_id=False)
    amp = M(arbitration_id=0x300, data=struct.pack("<i", 5000), is_extended_id=False)
    n = 0
    ready.set()
    while not stop.is_set():
        with contextlib.suppress(can.CanOperationError):  # the host's queue full (busy with another block)
            n = answer(bus, M, st, se, tp, hb, enc, iq, ohb, amp, base, n)
    bus.shutdown()


def answer(
    bus: Any, M: Any, st: Any, se: Any, tp: Any, hb: Any, enc: Any, iq: Any, ohb: Any, amp: Any, base: int, n: int
) -> int:
    if True:
        msg = bus.recv(0.05)
        if msg is None:
            return n
        aid = msg.arbitration_id
        if aid == 0x200:  # exo-rig-v1 DriveCommand: echo its counter
            bus.send(M(arbitration_id=0x281, data=st.data[:7] + msg.data[7:8], is_extended_id=False))
            bus.send(se)
        elif aid == 0x080:  # SYNC: the TPDOs
            for m in tp:
                bus.send(m)
            n += 1
            if n % 10 == 0:
                bus.send(hb)
        elif aid == base | 0x0D:  # Set_Input_Vel: the cyclic messages, as if due now
            bus.send(enc)
            bus.send(iq)
            bus.send(amp)
            n += 1
            if n % 5 == 0:
                bus.send(ohb)
    return n


def rig_file(folder: Path, channel: str, protocol: str) -> Any:
    from exo_cli.rig.config import load_rig_file
    from exo_cli.rig.emulators.cia402 import eds_path
    from exo_cli.rig.emulators.odrive import amplifier_dbc

    text = f'[can]\ninterface = "exo_unix"\nchannel = "{channel}"\n[imu]\nport = "/dev/null"\n'
    if protocol == "cia402":
        text += f'[drive]\nprotocol = "cia402"\n[drive.cia402]\neds = "{eds_path()}"\n'
        text += '[load_cell]\nsource = "cia402"\nobject = "0x2100:1"\nnewton_per_unit = 0.01\n'
    elif protocol == "odrive-cansimple":
        text += f'[drive]\nprotocol = "odrive-cansimple"\n[drive.odrive]\nnode_id = {ODRIVE_NODE}\n'
        text += f'[load_cell]\nsource = "can"\ndbc = "{amplifier_dbc()}"\nmessage = "LoadCell"\nsignal = "Force"\n'
    p = folder / f"{protocol}.toml"
    p.write_text(text)
    return load_rig_file(p)


class Canopen:
    """CiA 402 the way canopen's own API sends and decodes PDOs (for comparison)."""

    def __init__(self, link: Any) -> None:
        node = link.node
        node.tpdo.read(from_od=True)
        node.rpdo.read(from_od=True)
        for k, group in enumerate(link.tpdo_groups, start=1):
            m = node.tpdo[k]
            m.clear()
            for obj in group:
                m.add_variable(*obj)
            m.cob_id, m.enabled = link.tpdo_ids[k - 1], True
            m.subscribe()
        r = node.rpdo[1]
        r.clear()
        r.add_variable(0x6040)
        r.add_variable(0x60FF)
        r.cob_id, r.enabled = link.rpdo_id, True
        self.r, self.link, self.net = r, link, link.network
        self.cw, self.tv = r[0x6040], r[0x60FF]
        self.errors = 0

    def send(self, vel: float) -> None:
        self.cw.raw = 0x0F
        self.tv.raw = int(vel * 9.5493)
        try:
            self.r.transmit()
            self.net.sync.transmit()
        except Exception:  # a full queue on the other end (a stalled responder), as link.send counts it
            self.errors += 1

    def handle(self, msg: Any) -> None:
        self.net.notify(msg.arbitration_id, msg.data, msg.timestamp)


def make_link(protocol: str, rig: Any, bus: Any) -> Any:
    if protocol == "exo-rig-v1":
        from exo_cli.rig.drives.exo_rig_v1 import ExoRigV1Link

        return ExoRigV1Link(bus)
    if protocol.startswith("cia402"):
        from exo_cli.rig.drives.cia402 import Cia402Link

        link = Cia402Link(bus, rig)
        link._cw_idle = 0x07
        return link
    from exo_cli.rig.drives.odrive import OdriveLink

    return OdriveLink(bus, rig)


def encoder_of(protocol: str, link: Any) -> Any:
    """The command's encode step alone, as the link does it."""
    if protocol == "exo-rig-v1":
        vals = [0.5, 0.0, 1, 7]
        return lambda: link._encode(*vals)
    if protocol == "cia402":
        return lambda: link._rpdo.pack(0x0F, 5)
    if protocol == "cia402-canopen":
        c = link._canopen

        def enc() -> None:
            c.cw.raw = 0x0F
            c.tv.raw = 5
            _ = c.r.data

        return enc
    return lambda: link._vel_enc(0.1, 0.0)


def block(protocol: str, link: Any, ticks: int, out: dict[str, list[float]]) -> None:
    perf = time.perf_counter
    bus = link.bus
    enc = encoder_of(protocol, link)
    if protocol == "cia402-canopen":
        handle = link._canopen.handle
    else:  # exo-rig-v1's DriveLink._handle; the others' PolledLink._arrive (stamp, then decode)
        handle = link._handle if protocol == "exo-rig-v1" else link._arrive
    deadline = perf()
    for _ in range(ticks):
        deadline += 0.001
        while perf() < deadline - 0.0002:
            time.sleep(0.0001)
        while perf() < deadline:
            pass
        # the drain of the last tick's reply
        t_recv = t_dec = 0.0
        n = 0
        while n < 16:
            a = perf()
            msg = bus.recv(0.0)
            b = perf()
            t_recv += b - a
            if msg is None:
                break
            handle(msg)
            t_dec += perf() - b
            n += 1
        a = perf()
        enc()
        b = perf()
        if protocol == "cia402-canopen":
            link._canopen.send(0.5)
        else:
            link.send(1, 0.5, 0.0)
        c = perf()
        out["encode"].append(b - a)
        out["send"].append(max(0.0, (c - b) - (b - a)))
        out["receive"].append(t_recv)
        out["decode"].append(t_dec)
        out["total"].append((c - b) + t_recv + t_dec)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ticks", type=int, default=2000, help="ticks per block")
    ap.add_argument("--blocks", type=int, default=3, help="alternated blocks per protocol")
    args = ap.parse_args()
    import gc

    import can

    protocols = ["exo-rig-v1", "cia402", "cia402-canopen", "odrive-cansimple", "exo-rig-v1 (A/A)"]
    folder = Path(tempfile.mkdtemp())
    ctx = mp.get_context("spawn")
    results: dict[str, dict[str, list[float]]] = {
        p: {k: [] for k in ("encode", "send", "receive", "decode", "total")} for p in protocols
    }
    setups = {}
    for p in protocols:
        base = "exo-rig-v1" if p.startswith("exo-rig-v1") else "cia402" if p.startswith("cia402") else p
        channel = f"bench-{uuid.uuid4().hex[:8]}"
        stop, ready = ctx.Event(), ctx.Event()
        proc = ctx.Process(target=responder, args=(channel, stop, ready), daemon=True)
        proc.start()
        if not ready.wait(60):
            raise SystemExit("the responder process did not start")
        bus = can.Bus(interface="exo_unix", channel=channel)
        link = make_link(base, rig_file(folder, channel, base) if base != "exo-rig-v1" else None, bus)
        if p == "cia402-canopen":
            link._canopen = Canopen(link)
        setups[p] = (link, proc, stop)
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        for _ in range(args.blocks):
            for p in protocols:
                block(
                    "cia402-canopen" if p == "cia402-canopen" else p.split(" ")[0], setups[p][0], args.ticks, results[p]
                )
    finally:
        gc.enable()
        for link, proc, stop in setups.values():
            stop.set()
            proc.join(2)
            link.bus.shutdown()
    ref = float(np.median(results["exo-rig-v1"]["total"]))
    print(f"tick cost per protocol, us (median / p99), {args.blocks} x {args.ticks} ticks each, alternated")
    print(
        f"{'protocol':24} "
        + " ".join(f"{k:>15}" for k in ("encode", "send", "receive", "decode", "total"))
        + "   total/v1"
    )
    for p in protocols:
        r = results[p]
        cells = []
        for k in ("encode", "send", "receive", "decode", "total"):
            a = np.asarray(r[k][args.ticks // 10 :]) * 1e6  # the first ticks of the run warm up
            cells.append(f"{np.median(a):6.1f} / {np.percentile(a, 99):6.1f}")
        print(f"{p:24} " + " ".join(f"{c:>15}" for c in cells) + f"   {np.median(r['total']) / ref:5.2f}")
        print(f"{'':24} replies handled: {setups[p][0].received}")
    codec_costs(setups)


def codec_costs(setups: dict[str, Any]) -> None:
    """The CPU part alone, without the bus: decoding one tick's reply frames (prebuilt) and
    encoding one command, 20000 times each, in microseconds per tick (median of 5 rounds)."""
    import can

    M = can.Message
    replies = {
        "exo-rig-v1": [
            M(arbitration_id=0x281, data=struct.pack("<ihBB", 1000, 100, 1, 0), is_extended_id=False),
            M(arbitration_id=0x282, data=struct.pack("<ii", 5000, 100), is_extended_id=False),
        ],
        "cia402": [
            M(arbitration_id=0x181, data=struct.pack("<Hi", 0x0237, 100), is_extended_id=False),
            M(arbitration_id=0x281, data=struct.pack("<ih", 1000, 50), is_extended_id=False),
            M(arbitration_id=0x381, data=struct.pack("<i", 5000), is_extended_id=False),
        ],
        "odrive-cansimple": [
            M(arbitration_id=ODRIVE_NODE << 5 | 0x09, data=struct.pack("<ff", 1.0, 0.5), is_extended_id=False),
            M(arbitration_id=ODRIVE_NODE << 5 | 0x14, data=struct.pack("<ff", 0.2, 0.2), is_extended_id=False),
            M(arbitration_id=0x300, data=struct.pack("<i", 5000), is_extended_id=False),
        ],
    }
    replies["cia402-canopen"] = replies["cia402"]
    print("\ncodec only (no bus), us per tick, median of 5 rounds of 20000: decode the reply / encode the command")
    ref = None
    for p in ("exo-rig-v1", "cia402", "cia402-canopen", "odrive-cansimple"):
        link = setups[p][0]
        handle = link._canopen.handle if p == "cia402-canopen" else link._handle if p == "exo-rig-v1" else link._arrive
        enc = encoder_of(p, link)
        msgs = replies[p]
        dec_t, enc_t = [], []
        for _ in range(5):
            a = time.perf_counter()
            for _ in range(20000):
                for m in msgs:
                    handle(m)
            b = time.perf_counter()
            for _ in range(20000):
                enc()
            c = time.perf_counter()
            dec_t.append((b - a) / 20000 * 1e6)
            enc_t.append((c - b) / 20000 * 1e6)
        d, e = float(np.median(dec_t)), float(np.median(enc_t))
        ref = ref or (d + e)
        print(f"{p:24} decode {d:6.2f}  encode {e:6.2f}  sum/v1 {(d + e) / ref:5.2f}")


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main()
