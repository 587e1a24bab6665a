"""EMG outcomes, quality flags and the predicted reduction on inputs with known answers."""

from __future__ import annotations

import numpy as np

from exo_cli.emg import outcomes as O
from exo_cli.emg import quality as Q
from exo_cli.emg.predict import predicted_reduction
from exo_cli.models.biomechanics import spine_loads
from exo_cli.models.params import BodyParams


def test_outcomes_of_a_known_envelope() -> None:
    fs = 100.0
    # two cycles of 2 s: flexion 1 s at 10 (ch0) / 20 (ch1), extension 1 s ramping 0..99
    ramp = np.arange(100, dtype=float)
    one = np.concatenate([np.full(100, 10.0), ramp])
    env = np.stack([np.tile(one, 2), 2 * np.tile(one, 2)], axis=1)
    cycle = np.repeat([0, 1], 200)
    phase = np.tile(np.repeat([0, 1], 100), 2)
    per = O.cycle_outcomes(env, fs, cycle, phase, [0, 1], ("a", "b"), True)
    f = per[1]["a"]["flexion"]
    assert f["mean_pct_mvc"] == 10 and f["peak_pct_mvc"] == 10 and abs(f["iemg_pct_mvc_s"] - 10.0) < 1e-12
    e = per[0]["b"]["extension"]
    assert e["peak_pct_mvc"] == 198 and abs(e["apdf_p50"] - np.percentile(2 * ramp, 50)) < 1e-12
    assert abs(e["apdf_p10"] - np.percentile(2 * ramp, 10)) < 1e-12
    c = per[0]["a"]["cycle"]
    assert abs(c["mean_pct_mvc"] - one.mean()) < 1e-12
    s = O.summarise(per)
    assert s["a"]["flexion"]["mean_pct_mvc"] == {"mean": 10.0, "sd": 0.0}
    uv = O.cycle_outcomes(env, fs, cycle, phase, [0], ("a", "b"), False)
    assert set(uv[0]["a"]["cycle"]) == set(O.NAMES_UV)
    assert O.reduction_pct(30.0, 40.0) == 25.0 and O.reduction_pct(1.0, 0.0) is None


def test_quality_flags() -> None:
    fs = 2000.0
    rng = np.random.default_rng(0)
    n = 20000
    good = 50e-6 * rng.standard_normal(n)
    flat = 1e-8 * rng.standard_normal(n)
    clipped = np.clip(good * 3, -60e-6, 60e-6)
    mains = good + 100e-6 * np.sin(2 * np.pi * 60 * np.arange(n) / fs)
    raw = np.stack([good, flat, clipped, mains], axis=1)
    from exo_cli.emg.process import envelope

    q = Q.channel_quality(
        raw, envelope(raw, fs), fs, ("g", "f", "s", "m"), 0, np.zeros(4, int), np.array([[0, 1e-3], [5, 1e-3]])
    )
    assert q["g"]["ok"] and not q["g"]["clock_offset_jump"]
    assert q["f"]["flat"] and not q["g"]["flat"]
    assert q["s"]["saturated"] and not q["g"]["saturated"]
    assert q["m"]["mains"] and not q["g"]["mains"]
    q2 = Q.channel_quality(
        raw, envelope(raw, fs), fs, ("g", "f", "s", "m"), 2, np.array([0, 0, 0, 3]), np.array([[0, 1e-3], [5, 4e-3]])
    )
    assert q2["g"]["gaps"] == 2 and q2["m"]["gaps"] == 5 and q2["g"]["clock_offset_jump"] and not q2["g"]["ok"]


def test_predicted_reduction_is_eq9_twice() -> None:
    t = np.arange(0, 16, 0.01)
    theta = 1.6 * 0.5 * (1 - np.cos(2 * np.pi * t / 8))
    force = 200 * np.sin(theta)
    cycle = (t // 8).astype(int)
    phase = ((t % 8) >= 4).astype(int)
    body = BodyParams.for_subject(72, 1.72, load_mass_kg=15)
    out = predicted_reduction(t, theta, force, cycle, phase, body)
    fa = spine_loads(theta, force, body).erector_n
    fu = spine_loads(theta, 0.0, body).erector_n
    m = (cycle == 1) & (phase == 0)
    expected = 100 * (1 - fa[m].mean() / fu[m].mean())
    assert abs(out["cycles"][1]["flexion"]["reduction_pct"] - expected) < 1e-9
    assert 10 < out["file"]["cycle"]["reduction_pct"] < 60
    zero = predicted_reduction(t, theta, 0 * force, cycle, phase, body)
    assert zero["file"]["cycle"]["reduction_pct"] == 0.0
