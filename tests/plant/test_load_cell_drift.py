"""The simulated load cell's thermal zero drift (exo_cli.plant.sim.params.LoadCellParams): first
order towards a settled value drawn per subject within the temperature coefficient's bound, so it
settles within a few newtons instead of growing for ever (issue 11)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from exo_cli.plant.base import S_FORCE, new_commands, new_sensors
from exo_cli.plant.sim import kernel as K
from exo_cli.plant.sim.params import LoadCellParams, SimParams
from exo_cli.plant.sim.plant import SimElement, SimPlant
from exo_cli.protocol.schema import MotionConfig, TimingConfig


def plant_of(lc: LoadCellParams, n: int = 1, timing: TimingConfig | None = None) -> SimPlant:
    params = replace(SimParams(), load_cell=lc)
    els = [SimElement(params, MotionConfig(), seed=3, subject_index=i) for i in range(n)]
    return SimPlant(els, timing or TimingConfig(cycles=1))


def test_settled_drift_is_drawn_per_subject_within_the_bound() -> None:
    lc = LoadCellParams()
    assert lc.drift_bound_n == pytest.approx(1.5e-4 * 890.0 * 5.0)  # 0.67 N at the defaults
    drifts = plant_of(lc, n=200).p[:, K.P_LC_DRIFT]
    assert np.all(np.abs(drifts) <= lc.drift_bound_n)
    assert drifts.std() > 0.3 * lc.drift_bound_n  # drawn, both signs
    assert (drifts > 0).any() and (drifts < 0).any()
    # the largest the ranges allow is still a few newtons (design/plant.md: +-0.5 to 2 N)
    worst = LoadCellParams(zero_tempco_fs_per_k=3e-4, warm_up_rise_k=10.0)
    assert worst.drift_bound_n < 3.0


def test_drift_is_first_order_and_settles() -> None:
    """With the cable slack and the subject standing (a long lead-in), the reading is the offset
    plus drift_n (1 - exp(-t / tau)) through the drive's filter."""
    lc = LoadCellParams(noise_rms_n=0.0, drift_n=2.0, warm_up_tau_s=3.0, resolution_bits=24)
    timing = TimingConfig(cycles=1, lead_in_s=30.0)
    plant = plant_of(lc, timing=timing)
    sensors, commands = new_sensors(1), new_commands(1)
    seen = {}
    for k in range(25_000):
        plant.read(sensors)
        if k % 5000 == 0:
            seen[k / 1000.0] = sensors[0, S_FORCE]
        plant.command(commands)  # mode 0: the cable stays slack
        plant.advance()
    for t, f in seen.items():
        expected = lc.offset_n + 2.0 * (1.0 - math.exp(-t / 3.0))
        assert f == pytest.approx(expected, abs=0.02), t
    assert seen[20.0] == pytest.approx(lc.offset_n + 2.0, abs=0.01)  # settled, not growing
