"""``params.plant_spread``: design/plant.md's range of a [plant] key, one source for the recovery
draw (``twin.recovery.RANGES``) and for the values identification holds (``twin.identify.HELD``)."""

from __future__ import annotations

import pytest

from exo_cli.plant.sim.params import SimParams, plant_spread
from exo_cli.twin.identify import HELD
from exo_cli.twin.recovery import DRAWN, RANGES


def test_every_drawn_key_has_a_spread_around_its_nominal() -> None:
    nominal = SimParams()
    for key in DRAWN:
        lo, hi = plant_spread(key)
        section, name = key.split(".")
        assert lo < hi, key
        assert lo <= getattr(getattr(nominal, section), name) <= hi, key
    assert list(RANGES) == list(DRAWN)


def test_held_values_take_their_spread_from_the_parameters() -> None:
    assert HELD["imu_latency_s"][1] == plant_spread("imu.latency_s") == (0.005, 0.015)
    assert HELD["current_bandwidth_hz"][1] == plant_spread("drive.current_bandwidth_hz")


@pytest.mark.parametrize("key", ["cable.nothing", "motor.pulley_radius_m", "nothing", "imu."])
def test_a_key_without_a_spread_is_a_key_error(key: str) -> None:
    with pytest.raises(KeyError, match="has no spread"):
        plant_spread(key)
