"""Make data/daq_example.csv: a simulated trial logged as a DAQ would log it (see data/README.md).

Runs the paper's protocol on the simulated plant (subject S2, 3 cycles, seed 3), keeps every 4th
sample (a 250 Hz logger), and writes the columns a lab's DAQ software might: its own names,
time stamps in ms with +-0.2 ms of software jitter, the trunk angle and the motor position in
degrees, the load cell as its amplifier's output in volts (100 N/V, 0.012 V at zero force),
the motor current in mA, rounded to the DAQ's resolution; no cycle column.

    python data/make_daq_example.py            # rewrites data/daq_example.csv
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
NEWTON_PER_VOLT = 100.0  # the amplifier's calibration (as in the README's [load_cell] example)
ZERO_V = 0.012  # its output at zero force
DECIMATE = 4  # 1 kHz -> 250 Hz
JITTER_MS = 0.2


def main(out: Path = HERE / "daq_example.csv") -> None:
    from exo_cli.protocol import load_protocol
    from exo_cli.run.session import SessionOptions, run_session
    from exo_cli.trial.reader import load_trial

    proto = load_protocol(HERE.parent / "protocols" / "stoop-8s.toml")
    with tempfile.TemporaryDirectory() as tmp:
        res = run_session(proto, [proto.subject("S2")], SessionOptions(cycles=3, out=Path(tmp), seed=3))
        trial = load_trial(res.outcomes[0].path, truth=False)
    s = {k: v[::DECIMATE] for k, v in trial.signals.items()}
    rng = np.random.default_rng(3)
    t_ms = s["time"] * 1e3 + 1000.0 + rng.uniform(-JITTER_MS, JITTER_MS, s["time"].size)  # logger started 1 s early
    cols = {
        "t_ms": np.round(t_ms, 1),
        "imu_pitch_deg": np.round(np.degrees(s["trunk_angle"]), 3),
        "imu_gyro_dps": np.round(np.degrees(s["trunk_velocity"]), 2),
        "F_cmd_N": np.round(s["force_ref"], 2),
        "loadcell_V": np.round(s["force"] / NEWTON_PER_VOLT + ZERO_V, 4),
        "motor_I_mA": np.round(s["motor_current"] * 1e3, 1),
        "encoder_deg": np.round(np.degrees(s["motor_position"]), 2),
    }
    with out.open("w", encoding="utf-8") as fh:
        fh.write("# DAQ log, 250 Hz nominal; simulated trial (exo-cli data/make_daq_example.py); subject P02\n")
        fh.write(",".join(cols) + "\n")
        rows = np.column_stack(list(cols.values()))
        np.savetxt(fh, rows, delimiter=",", fmt="%.6g")
    print(f"wrote {out} ({out.stat().st_size / 1e3:.0f} kB, {rows.shape[0]} rows)", file=sys.stderr)


if __name__ == "__main__":
    main()
