"""The simulated plant kernel's own limit: ns per plant per substep at batch 1000.

1. ``plant.sim.kernel.advance`` on a batch of 1000 plants (S1's plant, seeds 0-999), velocity
   commands held, ``--ticks`` ticks of 20 substeps each, from rest (the wearer standing).
1b. ``advance`` where a trial runs it: 1000 states of S1's plants (seeds 0-9), 100 times
   evenly through a one-cycle trial after its tare (standing, flexion, extension, standing) as
   the loop runs it, each advanced by one tick from its state (``--repeat`` times); again with the
   drive's substep halved (40 substeps a tick from the same states): the difference is the
   substep's own arithmetic where the trial runs (2b), the rest the per-tick work of ``advance``
   (the trajectory, the load cell's noise and filter, the drive's sensor history).
2. The same substep arithmetic with no memory traffic: the substep's operations (CAN queue test,
   the drive's PI once per drive period, the current lag, the capstan tension with its two
   exponentials, the stiffening interface, tanh friction and gear efficiency, the motor, the
   backlash clamp, the friction state's exponential) on values held in registers, one plant's
   parameters, as many substeps as in 1.; a checksum keeps the compiler from dropping it.
3. A sweep's cost per plant-substep on the 10-cycle trial, from ``--sweep-variants`` variants
   run in batches of ``--batch-size`` through ``exo_cli.run.batch.run_batch`` as a sweep's worker
   runs them (the loop, controller, supervisor, recording, the rounding as stored; the compiled
   block of ``exo_cli.run.sim_block``; the loop's ring, kept from batch to batch, and its writer
   ``exo_cli.run.batch_sink``) in this process, so (3) / (2) and (3) / (2b) are how far the sweep
   engine is from the arithmetic's floor, and each batch's time against the floor (2) measured
   throughout it: (2) on two plants (about 1.5 ms) at every ``--floor-every``-th progress report
   of the loop (every 250 ticks), its CPU time taken out of the batch's (on a shared machine whole
   runs move by 20 % from minute to minute, and the two then see the same load); with
   ``--compare-loop`` also every tick through the loop's Python path, whose signals must equal
   the compiled block's bit for bit.

    python benchmarks/bench_kernel_limit.py [--ticks 400] [--repeat 30] [--sweep-variants 200] [--batch-size 100]
        [--compare-loop] [--floor-every 1]
"""

from __future__ import annotations

import argparse
import hashlib
import inspect
import math
import time
from pathlib import Path

import numba as nb
import numpy as np

from exo_cli.plant.sim import kernel as K

ROOT = Path(__file__).resolve().parents[1]


@nb.njit(cache=True, fastmath=False)
def arithmetic_only(p: np.ndarray, n_plants: int, n_sub: int) -> float:  # pragma: no cover - compiled
    """The substep arithmetic of ``kernel._advance_one`` on registers (see the module docstring)."""

    total = 0.0
    dt = 5e-5
    for b in range(n_plants):
        kb, t0, bl = p[20], p[21], p[9]
        k_low, stiffen, c_int, k_scale = p[23], p[24], p[25], p[65]
        ratio = p[6] / p[5]
        weps, inv_eta_d, eta_b = p[4], 1.0 / p[7], p[8]
        kt, visc, coulomb, inv_j = p[0], p[2], p[3], 1.0 / p[1]
        kpv, kiv_dt, imax, w_limit = p[14], p[15] * 5e-5, p[13], p[16]
        delta = p[19]
        cur_gain = 1.0 - math.exp(-dt / p[12])
        half_mu_theta = 0.15 + 1e-6 * b
        slack_offset = t0 / kb
        cur = iref = vint = w = q = z = u = 0.0
        xp = -t0 / kb
        xe = 0.0
        vref = 1.0
        applied, issued = 0, 0
        p_h = 0.0
        dpay = 1e-6
        for s in range(n_sub):
            if applied < issued and s * dt > 1.0:
                applied += 1
            if s % 1 == 0:
                wref = min(max(vref, -w_limit), w_limit)
                err = wref - w
                iref = kpv * err + vint
                if iref > imax:
                    iref = imax
                elif iref < -imax:
                    iref = -imax
                else:
                    vint += kiv_dt * err
            cur += (iref - cur) * cur_gain
            tension = t0 + kb * (xp - xe)
            tension = tension if tension > 0.0 else 0.0
            ez = math.exp(half_mu_theta * z)
            t_motor = tension * ez
            t_exo = tension / ez
            f_int = 0.0 if u <= 0.0 else k_low / stiffen * (math.exp(min(stiffen * k_scale * u, 30.0)) - 1.0)
            udot = (t_exo - f_int) / c_int
            u_new = u + udot * dt
            if u_new <= 0.0:
                u_new = 0.0
            sw = math.tanh(w / weps)
            eff = 0.5 * (1.0 + sw) * inv_eta_d + 0.5 * (1.0 - sw) * eta_b
            wdot = (kt * cur - t_motor * ratio * eff - visc * w - coulomb * sw) * inv_j
            w += wdot * dt
            q += w * dt
            xg = q * ratio
            lo = xg - 0.5 * bl
            hi = xg + 0.5 * bl
            p_h += dpay
            xe_new = u_new - p_h
            xp_new = min(max(xp, lo), hi)
            if xp_new > xe_new - slack_offset:
                xp_new = max(lo, xe_new - slack_offset)
            v_s = 0.5 * ((xp_new - xp) + (xe_new - xe)) / dt
            if v_s != 0.0:
                target = 1.0 if v_s > 0.0 else -1.0
                z = target + (z - target) * math.exp(-abs(v_s) * dt / delta)
            u, xp, xe = u_new, xp_new, xe_new
        total += w + z + cur + u
    return total


def signals_digest(signals: dict[str, np.ndarray]) -> str:
    """SHA-256 of a trial's signals, channel by channel (name, dtype, bytes)."""
    h = hashlib.sha256()
    for name, arr in signals.items():
        h.update(name.encode())
        h.update(str(arr.dtype).encode())
        h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()


def cycle_states() -> tuple[list[np.ndarray], np.ndarray]:
    """The plant's arrays (p, x, queue, starts, peaks, bends, keys, hist, rec) of S1's plants,
    seeds 0-9, at 100 ticks evenly through a one-cycle closed-loop trial after its tare, as the
    loop runs it: stacked, one row per (plant, tick), 1000 rows."""
    from exo_cli.control.controller import Controller
    from exo_cli.plant.sim.plant import SimElement, SimPlant
    from exo_cli.protocol import load_protocol
    from exo_cli.run.loop import ControlLoop
    from exo_cli.safety import supervisor as sup
    from exo_cli.trial.writer import SampleBuffer

    one = load_protocol(ROOT / "protocols" / "stoop-8s.toml", overrides={"timing.cycles": 1})
    s1 = one.subject("S1")
    timing = one.body.timing
    tare_ticks = int(round(timing.tare_s * timing.rate_hz))
    every = (timing.n_ticks - tare_ticks) // 100
    rows: list[list[np.ndarray]] = [[] for _ in range(9)]

    class Snapshots(SimPlant):
        """The simulated plant, its arrays copied before every ``every``-th advance (a subclass:
        the loop runs every tick through its Python path, the same calls)."""

        def advance(self) -> None:
            k = int(self.x[0, K.X_TICK])
            if k >= tare_ticks and k % every == 0:
                for j, a in enumerate((self.p, self.x, self.queue, self.starts, self.peaks, self.bends, self.keys,
                                       self.hist, self.rec)):  # fmt: skip
                    rows[j].append(a.copy())
            super().advance()

    plant = Snapshots([SimElement(one.sim_params["S1"], s1.motion, seed, 0) for seed in range(10)], timing)
    bodies = [one.body] * plant.batch
    controller = Controller([b.controller for b in bodies], [b.safety for b in bodies], timing.rate_hz)
    supervisor = sup.Supervisor([b.safety for b in bodies], timing.rate_hz, [b.controller.transmission for b in bodies])
    buffer = SampleBuffer.allocate(plant.batch, timing.n_ticks, ["signals"])
    result = ControlLoop(plant, controller, supervisor, timing, buffer).run()
    assert all(stop is None for stop in result.stops), "a plant of the cycle stopped"
    arrays = [np.ascontiguousarray(np.concatenate(r)[:1000]) for r in rows]
    return arrays, np.asarray(arrays[1][:, K.X_T])


def time_advance(arrays: list[np.ndarray], repeat: int) -> float:
    """CPU seconds of one ``kernel.advance`` call on ``arrays`` (each repetition from the same
    states; the copies are not timed): the fastest of ``repeat``."""
    best = math.inf
    for _ in range(repeat):
        work = [a.copy() for a in arrays]
        t0 = time.process_time()
        K.advance(*work)
        best = min(best, time.process_time() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ticks", type=int, default=400)
    ap.add_argument("--repeat", type=int, default=30, help="advance calls on the cycle's states (1b)")
    ap.add_argument("--sweep-variants", type=int, default=200)
    ap.add_argument("--batch-size", type=int, default=100, help="variants per batch (3), as exo sweep's default")
    ap.add_argument(
        "--compare-loop", action="store_true", help="(3) also every tick through the loop's Python path, compared"
    )
    ap.add_argument(
        "--floor-every", type=int, default=1, help="(3) the floor measured at every n-th progress report (250 ticks)"
    )
    a = ap.parse_args()
    from exo_cli.plant.sim.plant import SimElement, SimPlant
    from exo_cli.protocol import load_protocol
    from exo_cli.run.batch import Variant, run_batch

    proto = load_protocol(ROOT / "protocols" / "stoop-8s.toml")
    s1 = proto.subject("S1")
    batch = 1000
    plant = SimPlant([SimElement(proto.sim_params["S1"], s1.motion, i, 0) for i in range(batch)], proto.body.timing)
    nsub = int(round(plant.p[0, K.P_TICK_DT] / (plant.p[0, K.P_DRIVE_DT] / plant.p[0, K.P_NSUB])))
    cmd = np.zeros((batch, 3))
    cmd[:, 0], cmd[:, 1] = 1.0, 2.0
    plant.command(cmd)
    plant.advance()
    t0 = time.process_time()
    for _ in range(a.ticks):
        plant.command(cmd)
        plant.advance()
    kernel_ns = (time.process_time() - t0) / (a.ticks * batch * nsub) * 1e9
    p = plant.p[0].copy()
    arithmetic_only(p, 2, 10)
    t0 = time.process_time()
    chk = arithmetic_only(p, batch, a.ticks * nsub)
    floor_ns = (time.process_time() - t0) / (a.ticks * batch * nsub) * 1e9
    print(f"substeps per tick: {nsub}; batch {batch}; {a.ticks} ticks (checksum {chk:.3g})")
    print(f"(1) kernel.advance                      {kernel_ns:7.1f} ns per plant per substep")
    print(f"(2) same arithmetic, no memory traffic  {floor_ns:7.1f} ns per plant per substep")
    print(f"    kernel / arithmetic                 {kernel_ns / floor_ns:7.2f}x")
    floor_x = 1.0 / (floor_ns * 1e-9 * nsub * 1000.0)
    print(f"    the arithmetic's own limit: {floor_x:.0f}x real time per core (1 kHz ticks, {nsub} substeps each)")
    states, times = cycle_states()
    n_states = states[0].shape[0]
    c20 = time_advance(states, a.repeat)
    fine = [arr.copy() for arr in states]
    fine[0][:, K.P_DRIVE_DT] *= 0.5  # the drive's loop and the substep at 40 kHz: 40 substeps a tick
    c40 = time_advance(fine, a.repeat)
    cycle_ns = c20 / (n_states * nsub) * 1e9
    slope_ns = (c40 - c20) / (n_states * nsub) * 1e9
    per_tick_ns = (c20 - (c40 - c20)) / n_states * 1e9
    print(
        f"(1b) kernel.advance over the cycle       {cycle_ns:7.1f} ns per plant per substep ({n_states} states, "
        f"{times.min():.2f}-{times.max():.2f} s of the cycle, fastest of {a.repeat})"
    )
    print(f"(2b) the substep's arithmetic there      {slope_ns:7.1f} ns per plant per substep (40 substeps - 20)")
    print(f"     advance's per-tick work             {per_tick_ns:7.1f} ns per plant per tick")
    slope_x = 1.0 / (slope_ns * 1e-9 * nsub * 1000.0)
    print(f"     the cycle's arithmetic's own limit: {slope_x:.0f}x real time per core")
    if a.sweep_variants:
        from exo_cli.run import batch as run_batches
        from exo_cli.run import sim_block

        variants = [Variant(proto, s1, seed) for seed in range(a.sweep_variants)]
        run_batch(variants[:1])
        # the sweep's worker: one sample buffer (ring) for its batches (a tree without it: a fresh one each)
        reuse = "reuse_buffer" in inspect.signature(run_batch).parameters
        ticks = proto.body.timing.n_ticks
        # the floor (2) as it ran, two of its plants (each over its --ticks x 20 substeps): about 1.5 ms
        floor_plants, floor_subs = 2, a.ticks * nsub
        interleave = max(1, a.floor_every)

        class Floor:
            """The floor (2) measured throughout a batch: a short run every ``interleave``-th
            progress report of the loop (every 250 ticks), its CPU time taken out of the batch's
            (on a shared machine the two then see the same load, minute by minute)."""

            def __init__(self) -> None:
                self.cpu = 0.0
                self.substeps = 0
                self.calls = 0

            def __call__(self, tick: int, cycle: int, phase: int) -> None:
                self.calls += 1
                if self.calls % interleave:
                    return
                t0 = time.process_time()
                arithmetic_only(p, floor_plants, floor_subs)
                self.cpu += time.process_time() - t0
                self.substeps += floor_plants * floor_subs

        digests: dict[bool, list[str]] = {}
        paths = [(False, "every tick through the loop")] if a.compare_loop else []
        for enabled, label in [*paths, (True, "the compiled block (exo sweep)")]:
            sim_block.ENABLED = enabled
            if reuse:
                run_batches.release_buffer()  # each path maps its buffer once, as a fresh worker does
            digests[enabled] = []
            cpu = 0.0
            ratios = []
            floors = []
            for i in range(0, len(variants), a.batch_size):
                chunk = variants[i : i + a.batch_size]
                floor = Floor()
                t0 = time.process_time()
                kw = {"reuse_buffer": True} if reuse else {}
                trials = run_batch(chunk, progress=floor, **kw)
                cpu_i = time.process_time() - t0 - floor.cpu
                cpu += cpu_i
                floor_i = floor.cpu / floor.substeps * 1e9
                floors.append(floor_i)
                ratios.append(cpu_i / (len(chunk) * ticks * nsub) * 1e9 / floor_i)
                digests[enabled] += [signals_digest(t.signals) for t in trials]
                del trials
            sweep_ns = cpu / (a.sweep_variants * ticks * nsub) * 1e9
            x_real = a.sweep_variants * proto.body.timing.duration_s / cpu
            print(
                f"(3) run_batch {label}, {a.sweep_variants} variants of the 10-cycle trial in batches of "
                f"{a.batch_size}: {sweep_ns:.1f} ns per plant per substep, "
                f"{a.sweep_variants / cpu:.2f} variants/s/core, "
                f"{x_real:.0f}x real time per core ({sweep_ns / floor_ns:.2f}x (2), {sweep_ns / slope_ns:.2f}x (2b))"
            )
            print(
                f"    each batch against the floor (2) measured throughout it "
                f"({', '.join(f'{f:.1f}' for f in floors)} ns): "
                f"{', '.join(f'{r:.2f}x' for r in ratios)} (median {float(np.median(ratios)):.2f}x)"
            )
        if a.compare_loop:
            print(f"    every variant's signals equal bit for bit (as stored): {digests[False] == digests[True]}")
        print(
            f"    digest of every variant's signals: {hashlib.sha256(''.join(digests[True]).encode()).hexdigest()[:16]}"
        )


if __name__ == "__main__":
    main()
