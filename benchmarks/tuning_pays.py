"""Tuning pays, and never hands back a worse controller (issues 12 and 25): the whole chain
through the command line, on rig recordings of plants off the nominal one.

For each hidden plant (issue 25's soft one: a softer brace-tissue interface, more sheath friction,
a slower CAN link; its stiff one: a stiffer interface and cable, less friction; and plants drawn
across design/plant.md's ranges with ``twin.recovery.draw_plant``, seeds ``--seeds``):

1. ``exo run-trial`` 10 closed-loop cycles of S1 (``protocols/stoop-8s.toml``, seed 3) on it with
   the protocol's gains, written as a rig recording (``twin.recovery.as_rig_recording``:
   ``plant = "rig"``, no /truth, no plant values, the nominal protocol text);
2. ``exo identify`` that recording -> the twin;
3. ``exo tune --plant-params TWIN --protocol P --out TUNED``: the rule on the twin, its margins,
   and the checking replays (the recording's window on the twin at its estimate and the ends of
   its intervals, both gain sets); gains predicted worse are not written (exit 3): the protocol's
   gains are then what the lab keeps;
4. a new trial (seed 11, 10 cycles) on the hidden plant with the protocol's gains and with what
   ``exo tune`` handed back: the measured RMSE of each.

The issue asks: the tuned RMSE never above 1.05 x the protocol gains', and at least 20 % lower on
a plant softer than the rule assumes. The table: plant, identified filter and noise (with their
intervals, or what was kept), gains, predicted (the twin at its estimate) and measured RMSE of
both gain sets. The test suite holds the soft case on a short trial
(tests/twin/test_tune_check.py); this is not a test.

Usage: ``python benchmarks/tuning_pays.py [--out DIR] [--seeds 211 212 213] [--cycles 10]``.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"
NAMED = {
    "soft (issue 25)": {"interface.stiffness_scale": 0.5, "cable.mu": 0.17, "drive.can_delay_s": 0.002},
    "stiff (issue 25)": {"interface.stiffness_scale": 2.0, "cable.stiffness_n_per_m": 60_000.0, "cable.mu": 0.06},
}


def exo(*args: str, ok: tuple[int, ...] = (0,)) -> tuple[int, str]:
    script = Path(sys.executable).with_name("exo")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "exo_cli"]
    res = subprocess.run([*cmd, *args], capture_output=True, text=True, check=False)
    if res.returncode not in ok:
        raise SystemExit(f"exo {' '.join(args)} failed ({res.returncode}): {res.stderr or res.stdout}")
    return res.returncode, res.stdout + res.stderr


def rmse(output: str) -> float:
    m = re.search(r"RMS tracking error ([0-9.]+) N", output)
    if m is None:
        raise SystemExit(f"no RMS tracking error in: {output}")
    return float(m.group(1))


@dataclass
class Row:
    plant: str
    lowpass: str
    noise: str
    kp_ki_protocol: str
    kp_ki_tuned: str
    written: bool
    predicted_protocol_n: float
    predicted_tuned_n: float
    measured_protocol_n: float
    measured_tuned_n: float


def _value(pf_path: Path, key: str, unit: str) -> str:
    from exo_cli.twin.plantfile import load_plant_file

    e = load_plant_file(pf_path).parameters[key]
    if e.ci95_low is not None and e.ci95_high is not None:
        return f"{e.estimate:.3g} [{e.ci95_low:.3g}, {e.ci95_high:.3g}] {unit}"
    kept = "stated" if "stated" in e.method else "nominal"
    return f"{e.estimate:.3g} {unit} ({kept}: not identified)"


def _gains(path: Path) -> str:
    from exo_cli.protocol import load_protocol

    pid = load_protocol(path).body.controller.pid
    return f"{pid.kp_rad_s_per_n:.3f} / {pid.ki_rad_s2_per_n:.3f}"


def one(folder: Path, name: str, flat: dict[str, float], cycles: int) -> Row:
    from exo_cli.twin.plantfile import PlantFile, nest, write_plant_file
    from exo_cli.twin.recovery import as_rig_recording

    tag = re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")
    hidden = write_plant_file(folder / f"hidden-{tag}.toml", PlantFile(plant=nest(flat)), overwrite=True)
    sim = folder / f"sim-{tag}"
    run = ["-s", "S1", "--cycles", str(cycles), "-q", "--force", "--plant-params", str(hidden)]
    exo("run-trial", str(PROTOCOL), *run, "--seed", "3", "-o", str(sim))
    rec = as_rig_recording(next(sim.glob("*.h5")), folder / f"{tag}.h5")
    twin = folder / f"twin-{tag}.toml"
    exo("identify", str(rec), "--out", str(twin), "--force")
    tuned = folder / f"tuned-{tag}.toml"
    tune = ("tune", "--plant-params", str(twin), "--protocol", str(PROTOCOL), "--out", str(tuned), "--force")
    code, out = exo(*tune, ok=(0, 3))
    print(f"== {name}: exo tune")
    keep = ("checked", "estimate ", "tuned gains", "predicted")
    print("\n".join(line for line in out.splitlines() if any(k in line for k in keep)))
    est = next(line for line in out.splitlines() if line.strip().startswith("estimate "))
    pred = [float(x) for x in re.findall(r"([0-9.]+) N", est)]
    written = code == 0
    handed = tuned if written else PROTOCOL
    errors = {}
    for which, proto in (("protocol", PROTOCOL), ("tuned", handed)):
        _, o = exo("run-trial", str(proto), *run, "--seed", "11", "-o", str(folder / f"new-{which}-{tag}"))
        errors[which] = rmse(o)
    row = Row(
        plant=name,
        lowpass=_value(twin, "load_cell.lowpass_hz", "Hz"),
        noise=_value(twin, "load_cell.noise_rms_n", "N"),
        kp_ki_protocol=_gains(PROTOCOL),
        kp_ki_tuned=_gains(handed) + ("" if written else " (not written: predicted worse)"),
        written=written,
        predicted_protocol_n=pred[0],
        predicted_tuned_n=pred[1],
        measured_protocol_n=errors["protocol"],
        measured_tuned_n=errors["tuned"],
    )
    print(
        f"   measured: protocol {row.measured_protocol_n:.2f} N, handed back {row.measured_tuned_n:.2f} N "
        f"({row.measured_tuned_n / row.measured_protocol_n:.3f} x)"
    )
    return row


def table(rows: list[Row]) -> None:
    print(
        "\n| plant | load-cell filter | load-cell noise | kp / ki protocol | kp / ki handed back | predicted RMSE "
        "protocol / tuned | measured RMSE protocol / tuned | measured ratio |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r.plant} | {r.lowpass} | {r.noise} | {r.kp_ki_protocol} | {r.kp_ki_tuned} | "
            f"{r.predicted_protocol_n:.2f} / {r.predicted_tuned_n:.2f} N | {r.measured_protocol_n:.2f} / "
            f"{r.measured_tuned_n:.2f} N | {r.measured_tuned_n / r.measured_protocol_n:.3f} |"
        )


def main() -> None:
    from exo_cli.twin.recovery import draw_plant

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="keep the files here (default: a temporary folder)")
    ap.add_argument("--seeds", type=int, nargs="*", default=[211, 212, 213], help="drawn plants (recovery.draw_plant)")
    ap.add_argument("--cycles", type=int, default=10)
    ap.add_argument("--no-named", action="store_true", help="only the drawn plants")
    args = ap.parse_args()
    plants = {} if args.no_named else dict(NAMED)
    for seed in args.seeds:
        plants[f"drawn, seed {seed}"] = draw_plant(np.random.default_rng(seed))

    def run(folder: Path) -> None:
        table([one(folder, name, flat, args.cycles) for name, flat in plants.items()])

    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        run(args.out)
        return
    with tempfile.TemporaryDirectory() as tmp:
        run(Path(tmp))


if __name__ == "__main__":
    main()
