"""force_ref_law (trial-format.md): F_r of the impedance law before the minimum tension."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from exo_cli.protocol.load import load_protocol
from exo_cli.run.session import SessionOptions, run_session

ROOT = Path(__file__).resolve().parents[2]


def test_the_law_is_eq14_clamped_without_the_floor(tmp_path: Path) -> None:
    p = load_protocol(ROOT / "protocols" / "stoop-8s.toml")
    res = run_session(p, p.subjects[:1], SessionOptions(out=tmp_path, cycles=1, seed=2))
    with h5py.File(res.outcomes[0].path, "r") as f:
        s = {k: f["signals"][k][()] for k in ("force_ref_law", "force_ref", "trunk_angle", "trunk_velocity", "cycle")}
        step = f["signals/force_ref_law"].attrs["precision"]
    inside = s["cycle"] >= 0  # after the ramp: the law is eq. 14 on the recorded (tared) IMU
    law = np.clip(200.0 * np.sin(s["trunk_angle"]) + 20.0 * s["trunk_velocity"], 0.0, 250.0)
    np.testing.assert_allclose(s["force_ref_law"][inside], law[inside], atol=2 * step + 2 * 20 * 2.0**-17)
    # the reference is the law held at least at the minimum tension (8 N)
    np.testing.assert_allclose(s["force_ref"][inside], np.maximum(law[inside], 8.0), atol=0.01)
    assert np.any(s["force_ref"][inside] > s["force_ref_law"][inside] + 1.0)  # the floor shows
    assert np.all(s["force_ref_law"] <= s["force_ref"] + 1e-9) and np.all(np.isfinite(s["force_ref_law"]))
