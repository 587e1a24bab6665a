"""What a twin's cross-check bounds buy (``exo_cli.twin.cross_check``): a drifting load cell's
stop, with the protocol's nameplate bounds and with the bounds the plant's own twin supports.

For the protocol's S1 and for plants drawn across design/plant.md's ranges
(``twin.recovery.draw_plant``): a 10-cycle trial is recorded, stripped and identified
(``exo identify``'s full fit); the twin's bounds are laid over the protocol's ``[safety]``. Then,
on the same plant:

- two healthy 10-cycle trials (other seeds) with the twin's bounds: complete, or a false stop;
- a load-cell drift (``load-cell-drift``: -150 N/s from 5 s, near the peak force, and from 9 s,
  near upright; +150 N/s; -30 N/s) with each set of bounds: how long after the drift began the
  supervisor stopped, and the largest true cable force (``/truth/tension_exo``) up to the stop,
  against the 300 N the supervisor judges on the measured force.

The protocol's gains throughout, so that the bounds are the only difference. Prints figures; not a
test. Usage: ``python benchmarks/cross_check.py [--seeds 11 12 13 14 15] [--no-s1]``.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"
DRIFTS = ((5.0, -150.0), (9.0, -150.0), (5.0, 150.0), (5.0, -30.0))


def trial(
    overrides: dict[str, Any], seed: int, cycles: int, tmp: Path, drift: tuple[float, float] | None = None
) -> Any:
    """(status, stop time or None, the largest true force up to the stop, the trial's path)."""
    from exo_cli.plant.sim.faults import SimFault
    from exo_cli.protocol import load_protocol
    from exo_cli.run.session import SessionOptions, run_session
    from exo_cli.trial.reader import load_trial

    proto = load_protocol(PROTOCOL, {**overrides, "timing.cycles": cycles})
    faults = [SimFault(kind="load-cell-drift", at_s=drift[0], value=drift[1])] if drift else []
    out = Path(tempfile.mkdtemp(dir=tmp))
    outcome = run_session(proto, [proto.subjects[0]], SessionOptions(out=out, seed=seed, faults=faults)).outcomes[0]
    t = load_trial(outcome.path)
    stops = [e for e in t.events if e.kind != "tare"]
    time, tension = t.signals["time"], t.truth["tension_exo"] if t.truth else np.zeros(1)
    stop = stops[0].time_s if stops else None
    upto = time <= stop + 0.01 if stop is not None else np.ones(time.size, dtype=bool)
    return outcome.status, stop, float(np.max(tension[upto])), outcome.path


def measure(name: str, overrides: dict[str, Any], seed: int, tmp: Path) -> None:
    from exo_cli.protocol import load_protocol
    from exo_cli.twin.cross_check import cross_check_bounds
    from exo_cli.twin.identify import identify
    from exo_cli.twin.recovery import strip

    path = trial(overrides, seed, 10, tmp)[3]
    strip(path)
    pf = identify([path]).plant_file
    safety = load_protocol(PROTOCOL, overrides).body.safety
    b = cross_check_bounds(pf, safety)
    if b is None:
        print(f"{name}: the twin tells no bounds")
        return
    limit = safety.max_force_n
    print(
        f"{name}: the twin's bounds: current-implied force per N {b.gain_min:.3f}-{b.gain_max:.3f} "
        f"(spread {b.spread:.3f}); the protocol's "
        f"{safety.force_current_gain_min:.3f}-{safety.force_current_gain_max:.3f}"
    )
    tight = {**overrides, **{f"safety.{k}": v for k, v in b.safety_values().items()}}
    for s in (seed + 100, seed + 200):
        status, stop, peak, _ = trial(tight, s, 10, tmp)
        print(f"  healthy, 10 cycles, seed {s}, the twin's bounds: {status}, largest true force {peak:.0f} N")
    for at, rate in DRIFTS:
        cells = []
        for label, over in (("nameplate", overrides), ("twin", tight)):
            status, stop, peak, _ = trial(over, seed, 2, tmp, (at, rate))
            when = f"{stop - at:.2f} s" if stop is not None else "no stop"
            cells.append(f"{label} {when}, {peak:.0f} N{' (over the limit)' if peak > limit else ''}")
        print(f"  drift {rate:+.0f} N/s from {at:g} s: " + " | ".join(cells), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="*", default=[11, 12, 13, 14, 15])
    ap.add_argument("--no-s1", action="store_true", help="leave out the protocol's own S1")
    args = ap.parse_args()
    from exo_cli.twin.recovery import draw_plant, subject_overrides

    with tempfile.TemporaryDirectory() as tmp:
        if not args.no_s1:
            measure("S1 (the protocol's plant)", {}, 2, Path(tmp))
        for seed in args.seeds:
            measure(f"seed {seed}", subject_overrides(draw_plant(np.random.default_rng(seed))), seed, Path(tmp))


if __name__ == "__main__":
    main()
