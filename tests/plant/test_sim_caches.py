"""The simulated plant's caches (kernel.X_IMU_* for the IMU's held frame, kernel.X_TH1* for the
trunk angle at the tick's end) change no value: a trial whose caches are emptied before every
read and every advance, so that each value is computed afresh, is the same bit for bit as one
that uses them, in the loop's compiled block and tick by tick: through the tare, cycles and the
change of motion cycle, closed and open loop."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from exo_cli.control.controller import Controller
from exo_cli.plant.base import new_sensors
from exo_cli.plant.sim import kernel as K
from exo_cli.plant.sim.plant import SimElement, SimPlant
from exo_cli.protocol.load import Protocol, protocol_from_table
from exo_cli.run import sim_block
from exo_cli.run.loop import ControlLoop
from exo_cli.safety import supervisor as sup
from exo_cli.trial.writer import SampleBuffer

PROTOCOL = Path(__file__).resolve().parents[2] / "protocols" / "stoop-8s.toml"


class Uncached(SimPlant):
    """The simulated plant with its caches emptied before every read and every advance (a
    subclass: the loop runs every tick through these methods)."""

    def _empty(self) -> None:
        self.x[:, K.X_IMU_FRAME] = math.nan
        self.x[:, K.X_TH1_T] = math.nan
        self.x[:, K.X_EZ_ARG] = math.nan

    def read(self, sensors: np.ndarray) -> None:
        self._empty()
        super().read(sensors)

    def advance(self) -> None:
        self._empty()
        super().advance()


def _protocol(mode: str) -> Protocol:
    table = tomllib.loads(PROTOCOL.read_text(encoding="utf-8"))
    table["timing"]["cycles"] = 2  # two motion cycles: the cycle search moves on once
    table["controller"]["mode"] = mode
    return protocol_from_table(table, "", PROTOCOL)


def _trial(proto: Protocol, cls: type[SimPlant]) -> dict[str, np.ndarray]:
    timing = proto.body.timing
    elements = [
        SimElement(proto.sim_params[s.id], s.motion, seed, i) for i, s in enumerate(proto.subjects) for seed in (0, 1)
    ]
    plant = cls(elements, timing)
    bodies = [proto.body] * plant.batch
    controller = Controller([b.controller for b in bodies], [b.safety for b in bodies], timing.rate_hz)
    supervisor = sup.Supervisor([b.safety for b in bodies], timing.rate_hz, [b.controller.transmission for b in bodies])
    buffer = SampleBuffer.allocate(plant.batch, timing.n_ticks, ["signals", "truth"])
    result = ControlLoop(plant, controller, supervisor, timing, buffer).run()
    out = {g: buffer.data[g][:, : int(result.rows.max())].copy() for g in ("signals", "truth")}
    out["rows"] = result.rows.copy()  # open loop: the supervisor stops some plants, at these rows
    return out


@pytest.mark.parametrize("mode", ["closed-loop", "open-loop"])
def test_the_caches_change_no_value(mode: str, monkeypatch: pytest.MonkeyPatch) -> None:
    proto = _protocol(mode)
    fresh = _trial(proto, Uncached)
    cached = _trial(proto, SimPlant)  # the compiled block
    monkeypatch.setattr(sim_block, "ENABLED", False)
    tick_by_tick = _trial(proto, SimPlant)
    for group in ("signals", "truth", "rows"):
        assert fresh[group].tobytes() == cached[group].tobytes(), group
        assert fresh[group].tobytes() == tick_by_tick[group].tobytes(), group
    # the trial moved: the IMU's angle went through both cycles' bends
    angle = fresh["signals"][:, :, 1]
    assert float(np.nanmax(angle)) > 0.5


def test_a_cache_is_used_and_emptied_at_the_start() -> None:
    """After a tick the caches hold the frame and time just used; a new plant starts empty (NaN:
    no frame or time matches it)."""
    proto = _protocol("closed-loop")
    s = proto.subjects[0]
    plant = SimPlant([SimElement(proto.sim_params[s.id], s.motion, 3, 0)], proto.body.timing)
    assert math.isnan(plant.x[0, K.X_IMU_FRAME]) and math.isnan(plant.x[0, K.X_TH1_T])
    assert math.isnan(plant.x[0, K.X_EZ_ARG])
    sensors = new_sensors(1)
    plant.read(sensors)
    plant.advance()
    assert plant.x[0, K.X_IMU_FRAME] == 0.0
    assert plant.x[0, K.X_TH1_T] == plant.p[0, K.P_TICK_DT]
