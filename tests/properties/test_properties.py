"""Property-based tests (hypothesis): the force reference stays within [0, limit] for any sensor
sequence; any signal arrays round-trip through the writer and reader exactly."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from exo_cli.control.controller import Controller
from exo_cli.plant.base import C_CURRENT_REF, C_MODE, C_VELOCITY_REF, N_SENSORS, new_commands
from exo_cli.protocol.schema import ControllerConfig, ImpedanceConfig, PidConfig, SafetyConfig
from exo_cli.trial.reader import load_trial
from exo_cli.trial.schema import REQUIRED_SIGNALS, SIGNALS, TRUTH
from exo_cli.trial.writer import as_stored, write_trial_file

ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=200, deadline=None)
@given(
    samples=hnp.arrays(np.float64, st.tuples(st.integers(1, 40), st.just(N_SENSORS)), elements=ANY_FLOAT),
    ramp=st.floats(-10, 10),
    limit=st.floats(1.0, 1500.0),
    open_loop=st.booleans(),
    stiffness=st.floats(0, 2000),
    damping=st.floats(0, 500),
    inertia=st.floats(0, 100),
    linear=st.booleans(),
)
def test_force_reference_within_zero_and_limit(
    samples: np.ndarray,
    ramp: float,
    limit: float,
    open_loop: bool,
    stiffness: float,
    damping: float,
    inertia: float,
    linear: bool,
) -> None:
    imp = ImpedanceConfig(
        stiffness_n=stiffness,
        damping_n_s_per_rad=damping,
        inertia_n_s2_per_rad=inertia,
        stiffness_profile="linear" if linear else "sine",
    )
    cfg = ControllerConfig(
        mode="open-loop" if open_loop else "closed-loop",
        impedance=imp,
        pid=PidConfig(kp_rad_s_per_n=1.1, ki_rad_s2_per_n=7.4),
    )
    ctl = Controller([cfg], [SafetyConfig(force_ref_limit_n=limit, max_force_n=max(limit, 300.0))], 1000.0)
    cmd = new_commands(1)
    for row in samples:
        ctl.step(row[None, :], ramp, cmd)
        f = ctl.force_ref[0]
        assert 0.0 <= f <= limit
        assert np.isfinite(cmd).all()
        assert cmd[0, C_MODE] in (1.0, 2.0)
        assert abs(cmd[0, C_VELOCITY_REF]) <= cfg.pid.output_limit_rad_s
        assert 0.0 <= cmd[0, C_CURRENT_REF] <= cfg.transmission.current_limit_a


def _column(dtype: type, n: int) -> st.SearchStrategy[np.ndarray]:
    if np.dtype(dtype).kind == "f":
        elements = st.floats(allow_nan=True, allow_infinity=True, width=64)
    else:
        info = np.iinfo(dtype)
        elements = st.integers(int(info.min), int(info.max))
    return hnp.arrays(dtype, n, elements=elements)


@st.composite
def trials(draw: st.DrawFn) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    n = draw(st.integers(0, 300))
    signals = {ch.name: draw(_column(ch.dtype, n)) for ch in SIGNALS}
    truth = {ch.name: draw(_column(ch.dtype, n)) for ch in TRUTH}
    return signals, truth


ATTRS = {
    "software_version": "test",
    "created_utc": "2026-01-01T00:00:00Z",
    "plant": "sim",
    "subject": "S1",
    "load_kg": 15.0,
    "control_mode": "closed-loop",
    "rate_hz": 1000.0,
    "protocol_toml": "x = 1",
    "config_json": "{}",
    "seed": 1,
}


def _within_precision(got: np.ndarray, sent: np.ndarray, precision: float | None) -> None:
    sent = np.asarray(sent, dtype=got.dtype)
    if precision is None:
        np.testing.assert_array_equal(got, sent)
        return
    np.testing.assert_array_equal(np.isnan(got), np.isnan(sent))
    fin = np.isfinite(sent)
    np.testing.assert_array_equal(got[~fin & ~np.isnan(sent)], sent[~fin & ~np.isnan(sent)])
    assert np.all(np.abs(got[fin] - sent[fin]) <= precision / 2)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=trials(), status=st.sampled_from(["complete", "aborted", "running"]))
def test_signals_round_trip_to_their_stored_precision(
    tmp_path: Path, data: tuple[dict[str, np.ndarray], dict[str, np.ndarray]], status: str
) -> None:
    signals, truth = data
    path = tmp_path / "t.h5"
    write_trial_file(
        path, ATTRS, signals, truth=truth, status=status, reason="why" if status == "aborted" else "", overwrite=True
    )
    trial = load_trial(path)
    assert trial.status == status
    # exactly what the storage keeps: each channel rounded to its stated precision (exact if none)
    stored = as_stored({"signals": signals, "truth": truth})
    for ch in SIGNALS:
        got = trial.signals[ch.name]
        assert got.dtype == np.dtype(ch.dtype)
        np.testing.assert_array_equal(got, stored["signals"][ch.name])  # NaN == NaN here
        _within_precision(got, signals[ch.name], ch.precision)
    assert trial.truth is not None
    for ch in TRUTH:
        np.testing.assert_array_equal(trial.truth[ch.name], stored["truth"][ch.name])
        _within_precision(trial.truth[ch.name], truth[ch.name], ch.precision)
    assert set(REQUIRED_SIGNALS) <= set(trial.signals)
    assert math.isclose(trial.attrs["load_kg"], 15.0)


@pytest.fixture(scope="module")
def four_trials(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    from exo_cli.analysis.synthetic import SyntheticSpec, write_synthetic_trial

    out = tmp_path_factory.mktemp("order")
    return [
        write_synthetic_trial(
            out / f"t{i}.h5", SyntheticSpec(cycles=2 + i % 2, seed=i, subject=f"S{i}", friction_mu=0.05 * (i + 1))
        )
        for i in range(4)
    ]


def _numbers(block: object, prefix: str = "") -> dict[str, float]:
    out: dict[str, float] = {}
    if isinstance(block, dict):
        for k, v in block.items():
            out.update(_numbers(v, f"{prefix}.{k}"))
    elif isinstance(block, (int, float)) and not isinstance(block, bool):
        out[prefix] = float(block)
    return out


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(order=st.permutations(range(4)))
def test_metrics_do_not_depend_on_file_order(four_trials: list[Path], order: list[int]) -> None:
    from exo_cli.analysis import analyze_files

    base = analyze_files(four_trials)
    shuffled = analyze_files([four_trials[i] for i in order])
    a, b = _numbers(base["pooled"]), _numbers(shuffled["pooled"])
    assert a.keys() == b.keys() and a
    for key, value in a.items():
        assert math.isclose(value, b[key], rel_tol=1e-9, abs_tol=1e-12), key
    per_file = {f["path"]: _numbers(f) for f in base["files"]}
    for f in shuffled["files"]:
        assert _numbers(f) == pytest.approx(per_file[f["path"]], rel=1e-12)
