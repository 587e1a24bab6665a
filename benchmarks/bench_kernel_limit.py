"""The simulated plant kernel's own limit: ns per plant per substep at batch 1000.

1. ``plant.sim.kernel.advance`` on a batch of 1000 plants (S1's plant, seeds 0-999), velocity
   commands held, ``--ticks`` ticks of 20 substeps each.
2. The same substep arithmetic with no memory traffic: the substep's operations (CAN queue test,
   the drive's PI once per drive period, the current lag, the capstan tension with its two
   exponentials, the stiffening interface, tanh friction and gear efficiency, the motor, the
   backlash clamp, the friction state's exponential) on values held in registers, one plant's
   parameters, as many substeps as in 1.; a checksum keeps the compiler from dropping it.
3. A sweep's cost per plant-substep on the 10-cycle trial, from ``--sweep-variants`` variants
   run through ``exo_cli.run.batch.run_batch`` (the loop, controller, supervisor, recording) in
   this process, so (3) / (2) is how far the sweep engine is from the arithmetic's floor.

    python benchmarks/bench_kernel_limit.py [--ticks 400] [--sweep-variants 200]
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numba as nb
import numpy as np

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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ticks", type=int, default=400)
    ap.add_argument("--sweep-variants", type=int, default=200)
    a = ap.parse_args()
    from exo_cli.plant.sim import kernel as K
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
    if a.sweep_variants:
        from exo_cli.run import sim_block

        variants = [Variant(proto, s1, seed) for seed in range(a.sweep_variants)]
        run_batch(variants[:1])
        ticks = proto.body.timing.n_ticks
        tables = {}
        for label, enabled in (("tick by tick (before)", False), ("compiled block (after)", True)):
            sim_block.ENABLED = enabled
            t0 = time.process_time()
            tables[enabled] = run_batch(variants)
            cpu = time.process_time() - t0
            sweep_ns = cpu / (a.sweep_variants * ticks * nsub) * 1e9
            x_real = a.sweep_variants * proto.body.timing.duration_s / cpu
            print(
                f"(3) run_batch {label}, {a.sweep_variants} variants of the 10-cycle trial: {sweep_ns:.1f} ns per "
                f"plant per substep, {a.sweep_variants / cpu:.2f} variants/s/core, {x_real:.0f}x real time per "
                f"core ({sweep_ns / floor_ns:.2f}x the arithmetic's floor)"
            )
        same = all(
            x.signals[k].tobytes() == y.signals[k].tobytes()
            for x, y in zip(tables[False], tables[True], strict=True)
            for k in x.signals
        )
        print(f"    every variant's signals equal bit for bit (as stored): {same}")


if __name__ == "__main__":
    main()
