"""What limits the recovery's ceiling (issue 12): the held-out fit of a recording replayed on its
own true plant's mean, with the plant's unrecorded random processes switched off one at a time.

The ceiling (``exo_cli.twin.recovery.Case.ceiling_fit``) is the best any twin can reach under
``design/digital-twin.md``'s replay. Three random processes of the simulated plant are neither
recorded nor predictable, so they cap it:

- the per-cycle spread of the sheath bend (``cable.sheath_bend_cycle_variation``, design/plant.md
  [E] +-20 % per cycle): each cycle's friction differs at random; a replay can only predict the
  mean cycle (``twin.replay.mean_plant``);
- the IMU's slowly varying fusion error (``imu.dynamic_error_rad``, [E] 1-3 deg RMS below
  ``imu.dynamic_error_hz``): the replay's wearer follows the measured angle (the contract: "the
  measured angle stands in for the true one"), so the simulated cable is paid out for an angle
  that is off by this error;
- the load-cell noise (``load_cell.noise_rms_n``, [E] 0.1-0.5 N RMS): the recorded loop answered
  its own draw of it, which shows in the recorded current; a replay answers none.

For each seed of ``recovery.draw_plant`` the trial is recorded with the same seed as drawn and with
these switched off (one, two or all three), and each recording is replayed on the true plant's
mean, once from the measured angle (as a replay must) and once from ``/truth``'s angle (which no
replay has). The fit is on ``identify.split_cycles``' held-out cycles. Prints figures; not a test. Usage:
``python benchmarks/ceiling_sources.py [--seeds 11 12 13 14 15] [--cycles 10]``.
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SIGNALS = ("motor_current", "motor_velocity", "tracking_error", "force")
VARIANTS: dict[str, dict[str, float]] = {
    "as drawn": {},
    "no IMU fusion error": {"plant.imu.dynamic_error_rad": 0.0},
    "no sheath spread": {"plant.cable.sheath_bend_cycle_variation": 0.0},
    "neither": {"plant.imu.dynamic_error_rad": 0.0, "plant.cable.sheath_bend_cycle_variation": 0.0},
    "no load-cell noise": {"plant.load_cell.noise_rms_n": 0.0},
    "none of the three": {
        "plant.imu.dynamic_error_rad": 0.0,
        "plant.cable.sheath_bend_cycle_variation": 0.0,
        "plant.load_cell.noise_rms_n": 0.0,
    },
}


@contextlib.contextmanager
def motion_from_truth(true_angle: np.ndarray) -> Iterator[None]:
    """Within it, every replay's wearer follows ``true_angle`` (a recording's /truth, which no
    replay has) instead of the measured one: ``twin.replay.motion_table`` patched, and restored."""
    from exo_cli.plant.sim import kernel as K
    from exo_cli.twin import replay as rp

    table = rp.motion_table

    def from_truth(r: rp.Recording, latency_s: float, rate_hz: float = 500.0) -> np.ndarray:
        t = table(r, latency_s, rate_hz)
        t[: r.n, K.R_TRUE] = true_angle[: r.n]
        t[r.n, K.R_TRUE] = true_angle[r.n - 1]
        return t

    rp.motion_table = from_truth  # type: ignore[assignment]
    try:
        yield
    finally:
        rp.motion_table = table  # type: ignore[assignment]


def measure(seed: int, cycles: int, changes: dict[str, float], out: Path) -> tuple[dict[str, float], ...]:
    """Held-out fits of the true plant's mean replay: from the measured angle, from the true one."""
    import h5py

    from exo_cli.protocol import load_protocol
    from exo_cli.run.session import SessionOptions, run_session
    from exo_cli.twin import replay as rp
    from exo_cli.twin.identify import split_cycles
    from exo_cli.twin.recovery import draw_plant, subject_overrides

    flat = draw_plant(np.random.default_rng(seed))
    overrides = subject_overrides(flat)
    overrides["timing.cycles"] = cycles
    overrides.update({k.replace("plant.", "subjects.*.plant.", 1): v for k, v in changes.items()})
    proto = load_protocol(ROOT / "protocols" / "stoop-8s.toml", overrides)
    subject = proto.subjects[0]
    true = rp.mean_plant(proto.sim_params[subject.id])
    res = run_session(proto, [subject], SessionOptions(out=out, seed=seed, force=True))
    path = res.outcomes[0].path
    with h5py.File(path, "r") as f:
        true_angle = np.asarray(f["truth/trunk_angle"][:], dtype=np.float64)
    rec = rp.load_recording(path)
    hold = split_cycles(rec).hold
    measured = rp.simulate(rec, [true])[0]
    with motion_from_truth(true_angle):
        ideal = rp.simulate(rec, [true])[0]
    return rp.fits(rec.signals, measured.signals, hold), rp.fits(rec.signals, ideal.signals, hold)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13, 14, 15])
    ap.add_argument("--cycles", type=int, default=10)
    args = ap.parse_args()
    head = " | ".join(s.replace("motor_", "") for s in SIGNALS)
    print(f"held-out fit %, true plant's mean replay from the measured angle (from the true angle): {head}")
    with tempfile.TemporaryDirectory() as tmp:
        for seed in args.seeds:
            for name, changes in VARIANTS.items():
                out = Path(tmp) / f"{seed}-{len(changes)}-{abs(hash(name))}"
                measured, ideal = measure(seed, args.cycles, changes, out)
                cells = " | ".join(f"{measured[s]:5.1f} ({ideal[s]:5.1f})" for s in SIGNALS)
                print(f"seed {seed:3d}  {name:20s} {cells}", flush=True)


if __name__ == "__main__":
    main()
