"""The closed-loop force bandwidth on the simulated plant for the protocol's PID gains and for the
gains x0.5 and x2 (issue 15): ``protocols/bench-chirp.toml`` run on the simulated plant with
``controller.pid.kp_rad_s_per_n`` and ``ki_rad_s2_per_n`` both scaled (the PI zero stays where
it is), analysed with ``exo analyze``'s functions, beside the prediction of the loop model on
the same plant's parameters (:mod:`exo_cli.control.loop_model` at the bias force) and of the
designed loop (``exo tune``'s design inputs: the stiffest wearer expected), both by the same
definition on the frequencies that counted in the measurement.

Not a timing benchmark: the figures are control-loop figures, the same on a busy machine.
Prints one table; it is not a test. Usage:
``python benchmarks/bench_force_bandwidth.py [--scales 0.5,1,2] [--protocol PATH] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def measure(protocol: Path, scale: float, seed: int, out: Path) -> dict[str, Any]:
    """One chirp trial with the PI gains scaled; its bench block and the predictions' metrics."""
    from exo_cli.analysis.bench import (
        FrequencyResponse,
        analyze_bench,
        bandwidth_metrics,
        excited_band,
        response_from_spectra,
    )
    from exo_cli.analysis.bench_predict import predict
    from exo_cli.analysis.report import analyze_trials
    from exo_cli.protocol import load_protocol
    from exo_cli.run.session import SessionOptions, run_session
    from exo_cli.trial.reader import load_trial

    base = load_protocol(protocol)
    pid = base.body.controller.pid
    proto = load_protocol(
        protocol,
        {
            "controller.pid.kp_rad_s_per_n": pid.kp_rad_s_per_n * scale,
            "controller.pid.ki_rad_s2_per_n": pid.ki_rad_s2_per_n * scale,
        },
    )
    res = run_session(proto, [proto.subjects[0]], SessionOptions(out=out / f"x{scale:g}", seed=seed))
    trial = load_trial(res.outcomes[0].path)
    measured = analyze_trials([trial])["bench"]["frequency_response"]
    # the predictions by the same definition, on the frequencies that counted in the measurement
    sig = trial.signals
    rate = proto.body.timing.rate_hz
    bench = analyze_bench("chirp", sig, sig["cycle"] >= 0, rate, excited_band(trial.attrs["config_json"]))
    assert bench.spectra is not None
    counted = response_from_spectra(bench.spectra, bench.band_hz)
    freq = counted.freq_hz[counted.counted]
    ones = np.ones(freq.size)
    predicted = {}
    for p in predict(trial, freq, np.linspace(0, 1, 2)):
        predicted[p.source] = bandwidth_metrics(FrequencyResponse(freq, p.h, ones, ones.astype(bool), 0, 0))
    return {
        "scale": scale,
        "status": trial.status,
        "measured": measured,
        "predicted": predicted,
        "kp": pid.kp_rad_s_per_n * scale,
        "ki": pid.ki_rad_s2_per_n * scale,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scales", default="0.5,1,2")
    ap.add_argument("--protocol", type=Path, default=ROOT / "protocols" / "bench-chirp.toml")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    scales = [float(s) for s in args.scales.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        rows = [measure(args.protocol, s, args.seed, Path(tmp)) for s in scales]

    def f(v: Any, d: int) -> str:
        return "-" if v is None else f"{v:.{d}f}"

    print(f"{args.protocol.name}, simulated plant (seed {args.seed}); bandwidth as design/metrics.md defines it")
    print(
        f"{'gains':>6} {'kp':>6} {'ki':>7} {'status':>9} | {'measured':>9} {'phase':>7} {'peak':>6} | "
        f"{'plant model':>11} {'phase':>7} {'peak':>6} | {'designed':>9}"
    )
    units = f"{'Hz':>9} {'deg':>7} {'dB':>6} | {'Hz':>11} {'deg':>7} {'dB':>6} | {'Hz':>9}"
    print(f"{'':>6} {'':>6} {'':>7} {'':>9} | {units}")
    for r in rows:
        m, pl, de = r["measured"], r["predicted"].get("plant", {}), r["predicted"].get("design", {})
        print(
            f"{'x' + format(r['scale'], 'g'):>6} {r['kp']:6.3f} {r['ki']:7.3f} {r['status']:>9} | "
            f"{f(m['bandwidth_hz'], 2):>9} {f(m['phase_at_bandwidth_deg'], 1):>7} {f(m['peak_db'], 2):>6} | "
            f"{f(pl.get('bandwidth_hz'), 2):>11} {f(pl.get('phase_at_bandwidth_deg'), 1):>7} "
            f"{f(pl.get('peak_db'), 2):>6} | {f(de.get('bandwidth_hz'), 2):>9}"
        )


if __name__ == "__main__":
    main()
