"""Identified or not (design/digital-twin.md, "The plant file"): a value whose 95 % interval spans
more than a factor of 2, or whose estimate lies outside design/plant.md's range, is not
identified; the plant file keeps the nominal value, or the rig file's stated one, and says why."""

from __future__ import annotations

import json
import math

import pytest

from exo_cli.plant.sim.params import SimParams
from exo_cli.twin import identify, screen

NOMINAL = SimParams()


@pytest.mark.parametrize(
    ("estimate", "ci", "rng", "why"),
    [
        (29.3, (21.8, 39.4), (20.0, 50.0), ""),  # the soft plant's filter once the path is mended
        (2.31, (0.49, 10.87), (20.0, 50.0), "spans a factor of 22.2"),  # issue 25's table
        (2.31, (2.0, 2.6), (20.0, 50.0), "outside design/plant.md's range 20-50"),
        (0.3, (0.0, 0.5), (0.1, 0.5), "reaches zero"),
        (1.0, (float("nan"), 2.0), None, "no finite estimate"),
        (1.78, (1.2, 2.41), None, "spans a factor of 2.0"),  # lumped: the factor alone
        (1.78, (1.2, 2.39), None, ""),
    ],
)
def test_why_not_identified(
    estimate: float, ci: tuple[float, float], rng: tuple[float, float] | None, why: str
) -> None:
    got = screen.why_not_identified(estimate, ci, rng)
    assert (why in got) if why else got == "", got


def test_a_rejected_value_keeps_the_stated_one_else_nominal() -> None:
    r = screen.screen(2.31, (0.49, 10.87), (20.0, 50.0), nominal=30.0)
    assert r is not None and r.kept == 30.0 and r.kept_from == "nominal"
    assert "2.31" in r.method() and "[0.49, 10.87]" in r.method() and "factor of 22.2" in r.method()
    s = screen.screen(2.31, (0.49, 10.87), (20.0, 50.0), nominal=30.0, stated=45.0)
    assert s is not None and s.kept == 45.0 and s.kept_from == "the rig file's stated value"
    assert screen.screen(29.3, (21.8, 39.4), (20.0, 50.0), nominal=30.0) is None


def _attrs(load_cell: dict[str, object], plant: str = "rig") -> dict[str, object]:
    return {"plant": plant, "config_json": json.dumps({"plant": {"rig": {"load_cell": load_cell}}})}


def test_the_rig_files_stated_amplifier() -> None:
    assert screen.stated_load_cell(_attrs({"lowpass_hz": 40.0, "noise_rms_n": 0.2})) == {
        "lowpass_hz": 40.0,
        "noise_rms_n": 0.2,
    }
    assert screen.stated_load_cell(_attrs({"lowpass_hz": 0.0, "noise_rms_n": 0.0})) == {}  # 0: not stated
    assert screen.stated_load_cell(_attrs({"lowpass_hz": 40.0}, plant="sim")) == {}  # a sim file's plant is the answer
    assert screen.stated_load_cell({"plant": "rig", "config_json": "not json"}) == {}
    assert screen.stated_load_cell(_attrs({"lowpass_hz": "forty"})) == {}


def test_the_rig_config_takes_the_stated_amplifier() -> None:
    from exo_cli.config import from_mapping
    from exo_cli.rig.daq import LoadCellConfig

    lc = from_mapping(LoadCellConfig, {"lowpass_hz": 40.0, "noise_rms_n": 0.25}, source="rig.toml")
    assert (lc.lowpass_hz, lc.noise_rms_n) == (40.0, 0.25)
    assert LoadCellConfig().lowpass_hz == 0.0  # not stated unless the rig file says so


def _estimates() -> tuple[dict[str, float], dict[str, tuple[float, float]], dict[str, str]]:
    est = identify.true_named(NOMINAL)
    est.update({k: v for k, v in identify.true_lumped(NOMINAL).items() if k.startswith("series_stiffness")})
    ci = {k: (0.95 * v, 1.05 * v) for k, v in est.items()}
    return est, ci, {k: "some fit" for k in est}


def test_the_plant_file_keeps_nominal_and_says_what_it_rejected() -> None:
    est, ci, method = _estimates()
    est["lowpass_hz"], ci["lowpass_hz"] = 2.31, (0.49, 10.87)  # issue 25's filter
    est["coulomb"], ci["coulomb"] = 0.02, (0.012, 0.031)  # a factor of 2.6
    rejected: dict[str, screen.Rejected] = {}
    identify._screen(est, ci, method, rejected, tuple(identify.SCREENED), {})
    assert set(rejected) == {"lowpass_hz", "coulomb"}
    assert est["lowpass_hz"] == NOMINAL.load_cell.lowpass_hz and "lowpass_hz" not in ci
    params, _ = identify._report(est, ci, method, identify.plant_flat(est))
    lp = params["load_cell.lowpass_hz"]
    assert lp.estimate == NOMINAL.load_cell.lowpass_hz and lp.ci95_low is None
    assert lp.method.startswith("not identified") and "2.31" in lp.method and "factor of 22.2" in lp.method
    assert params["motor.coulomb_nm"].method.startswith("not identified")
    assert params["load_cell.noise_rms_n"].ci95_low is not None  # identified: kept with its interval


def test_a_rejected_filter_takes_the_rig_files_stated_one() -> None:
    est, ci, method = _estimates()
    est["lowpass_hz"], ci["lowpass_hz"] = 2.31, (0.49, 10.87)
    rejected: dict[str, screen.Rejected] = {}
    identify._screen(est, ci, method, rejected, ("lowpass_hz",), {"lowpass_hz": 42.0})
    assert est["lowpass_hz"] == 42.0 and "the rig file's stated value 42" in method["lowpass_hz"]


def test_an_unsupported_series_stiffness_takes_the_interface_back_to_nominal() -> None:
    est, ci, method = _estimates()
    k150 = est["series_stiffness_150n"]
    ci["series_stiffness_150n"] = (0.4 * k150, 1.2 * k150)
    est["k_low_scaled_n_per_m"] *= 3.0
    rejected: dict[str, screen.Rejected] = {}
    identify._screen(est, ci, method, rejected, tuple(identify.SCREENED), {})
    assert set(rejected) == {"series_stiffness_150n"}
    assert math.isclose(est["k_low_scaled_n_per_m"], NOMINAL.interface.stiffness_low_n_per_m)
    assert "k_low_scaled_n_per_m" not in ci and "series_stiffness_50n" not in ci
