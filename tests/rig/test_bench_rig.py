"""The bench chirp on the rig emulator (python-can ``virtual`` bus, a pseudo-terminal): the trial
completes, and ``exo analyze`` gives the same closed-loop force bandwidth as the simulated plant
of the same protocol, within 10 %.

A shortened sweep (0.3 to 30 Hz over 20 s: Welch's 8 segments of 4.4 s resolve 0.23 Hz, against a
bandwidth near 3 Hz) keeps the real-time run near 22 s; both sides of the comparison run the same
sweep, and the simulated one gives the same bandwidth within 1 % over seeds 0 and 1. The drive and IMU
timeouts are relaxed as in ``test_rig_end_to_end`` (this machine stops every CPU for tens of
milliseconds a few times a second); the design values are what ``test_rig_faults`` checks.
"""

from __future__ import annotations

import json
import re
import time
import tomllib
from pathlib import Path
from typing import Any

import pytest
from rig_harness import RELAXED_LIMITS, RELAXED_TRIAL_SAFETY, RELAXED_WATCHDOG_S, dump_toml, emulated_rig, run_trial_cli
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.protocol import load_protocol
from exo_cli.run.session import SessionOptions, run_session

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]
ATTEMPTS = 3
DISTURBED_S = 0.04


def short_chirp(path: Path) -> Path:
    data = tomllib.loads((ROOT / "protocols" / "bench-chirp.toml").read_text(encoding="utf-8"))
    # the standing periods shortened too (2.5 s + 1.5 s in the bundled protocol): the analysis
    # takes the excitation window only (cycle 0), and the reference holds the bias for 0.3 s
    # after its ramp before the sweep starts
    data["timing"].update(flexion_s=10.0, extension_s=10.0, lead_in_s=1.0, tare_s=0.3, ramp_s=0.4, lead_out_s=0.5)
    data["controller"]["reference"].update(f_start_hz=0.3)
    data["safety"].update(RELAXED_TRIAL_SAFETY)
    path.write_text(dump_toml(data), encoding="utf-8")
    return path


def bandwidth(paths: list[str]) -> dict[str, Any]:
    res = CliRunner().invoke(app, ["analyze", *paths, "--json"])
    assert res.exit_code == 0, res.output
    return dict(json.loads(res.output)["bench"]["frequency_response"])


def test_chirp_on_the_emulated_rig_gives_the_simulated_bandwidth(
    tmp_path: Path, stall_probe: Any, lock_probe: Any
) -> None:
    proto_path = short_chirp(tmp_path / "chirp.toml")
    proto = load_protocol(proto_path)
    subj = proto.subject("S1")
    notes = []
    for attempt in range(1, ATTEMPTS + 1):
        d = tmp_path / f"attempt{attempt}"
        d.mkdir()
        with emulated_rig(d, proto, subj, limits=RELAXED_LIMITS, watchdog_s=RELAXED_WATCHDOG_S) as rig:
            t0 = time.perf_counter()
            res = run_trial_cli(proto_path, rig.rig_path, d / "out")
            t1 = time.perf_counter()
            time.sleep(0.2)
        if res.exit_code == 0:
            break
        stall = max(stall_probe.longest(t0, t1), lock_probe.longest(t0, t1))
        notes.append(
            f"attempt {attempt}: exit {res.exit_code}: {res.output.strip()[-300:]} (longest stall {stall * 1e3:.0f} ms)"
        )
        print(notes[-1])
        assert res.exit_code == 3 and stall > DISTURBED_S, "\n".join(notes)
    else:
        pytest.fail("\n".join(notes))
    m = re.search(r"wrote (\S+) \(complete, (\d+) samples\)", res.output)
    assert m, res.output
    assert int(m.group(2)) == proto.body.timing.n_ticks
    rig_fr = bandwidth([m.group(1)])
    sim = run_session(proto, [subj], SessionOptions(out=tmp_path / "sim", seed=0))
    sim_fr = bandwidth([str(sim.outcomes[0].path)])
    print(
        f"bandwidth rig emulator {rig_fr['bandwidth_hz']:.2f} Hz (phase {rig_fr['phase_at_bandwidth_deg']:.1f} deg, "
        f"peak {rig_fr['peak_db']:.2f} dB) vs simulated plant {sim_fr['bandwidth_hz']:.2f} Hz "
        f"(phase {sim_fr['phase_at_bandwidth_deg']:.1f} deg, peak {sim_fr['peak_db']:.2f} dB)"
    )
    assert rig_fr["bandwidth_hz"] == pytest.approx(sim_fr["bandwidth_hz"], rel=0.10)
