"""The calibration targets of design/plant.md, measured from trial files with exo analyze's own
functions: they come out of the physics and the stated PID design rule, not out of tuning."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from exo_cli.analysis import analyze_files
from exo_cli.protocol import load_protocol
from exo_cli.run.session import SessionOptions, run_session

OPEN_LOOP_LIMIT = {"safety.max_force_n": 450.0}  # measure the open loop's overshoot, do not stop it


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory, protocol_path: Path) -> dict[str, dict]:  # type: ignore[type-arg]
    """The paper's whole session (3 subjects x 10 cycles), closed and open loop, analysed."""
    out = tmp_path_factory.mktemp("calibration")
    docs = {}
    for mode, overrides in (("closed-loop", {}), ("open-loop", OPEN_LOOP_LIMIT)):
        proto = load_protocol(protocol_path, overrides=overrides)
        res = run_session(proto, proto.subjects, SessionOptions(mode=mode, out=out / mode))
        assert [o.status for o in res.outcomes] == ["complete"] * 3
        docs[mode] = analyze_files([o.path for o in res.outcomes])
    return docs


def test_closed_loop_error_is_a_few_percent_of_200_n(session: dict[str, dict]) -> None:  # type: ignore[type-arg]
    t = session["closed-loop"]["pooled"]["tracking"]
    assert 1.0 <= 100 * t["rmse_n"] / 200.0 <= 6.0
    assert sum(f["complete_cycles"] for f in session["closed-loop"]["files"]) == 30


def test_open_loop_error_is_at_least_three_times_closed(session: dict[str, dict]) -> None:  # type: ignore[type-arg]
    closed = session["closed-loop"]["pooled"]["tracking"]["rmse_n"]
    opened = session["open-loop"]["pooled"]["tracking"]["rmse_n"]
    assert opened >= 3 * closed
    assert opened >= 10.0  # tens of newtons


def test_hysteresis_loop_in_both_modes(session: dict[str, dict]) -> None:  # type: ignore[type-arg]
    for mode in ("closed-loop", "open-loop"):
        h = session[mode]["pooled"]["hysteresis"]
        assert h["branch_ratio"] >= 1.1, mode
        assert h["loop_area_an_mean"] > 0.0
        assert h["higher_branch"] in ("loading", "unloading")


def test_virtual_spring_slope_near_design(session: dict[str, dict]) -> None:  # type: ignore[type-arg]
    lin = session["closed-loop"]["pooled"]["linearity"]
    assert abs(lin["slope_deviation_pct"]) < 5.0
    assert lin["force"]["r2"] > 0.95


#: a low and a high sheath friction (design/plant.md's range of cable.mu)
FRICTIONS = (0.04, 0.18)


@pytest.fixture(scope="module")
def friction_sessions(tmp_path_factory: pytest.TempPathFactory, protocol_path: Path) -> Callable[[str], list[dict]]:  # type: ignore[type-arg]
    """The 3 subjects x 3 cycles at each of FRICTIONS in one mode, analysed; each mode simulated
    once in the module (the closed loop's serves both friction tests)."""
    done: dict[str, list[dict]] = {}  # type: ignore[type-arg]

    def analysed(mode: str) -> list[dict]:  # type: ignore[type-arg]
        if mode not in done:
            out = tmp_path_factory.mktemp(f"friction-{mode}")
            docs = []
            for mu in FRICTIONS:
                proto = load_protocol(protocol_path, overrides={"plant.cable.mu": mu, **OPEN_LOOP_LIMIT})
                res = run_session(proto, proto.subjects, SessionOptions(mode=mode, cycles=3, out=out / f"{mu}"))
                docs.append(analyze_files([o.path for o in res.outcomes]))
            done[mode] = docs
        return done[mode]

    return analysed


@pytest.mark.parametrize("mode", ["closed-loop", "open-loop"])
def test_loop_widens_with_sheath_friction(mode: str, friction_sessions: Callable[[str], list[dict]]) -> None:  # type: ignore[type-arg]
    widths = []
    for doc in friction_sessions(mode):
        h = doc["pooled"]["hysteresis"]
        widths.append((h["loop_area_an_mean"], h["max_branch_gap_a"]))
    assert widths[1][0] > widths[0][0]
    if mode == "closed-loop":
        assert widths[1][1] > widths[0][1]


def test_closed_loop_error_grows_with_sheath_friction(friction_sessions: Callable[[str], list[dict]]) -> None:  # type: ignore[type-arg]
    """The closed-loop sessions of the loop test (the raised force limit is never reached there:
    the loop holds the force near 200 N)."""
    rmse = [doc["pooled"]["tracking"]["rmse_n"] for doc in friction_sessions("closed-loop")]
    assert rmse[1] > rmse[0]


def test_halving_the_integration_step_changes_rmse_by_under_2_percent(protocol_path: Path, tmp_path: Path) -> None:
    rmse = []
    for n in (1, 2):
        proto = load_protocol(protocol_path, overrides={"plant.integration.substeps_per_drive_period": n})
        res = run_session(proto, proto.subjects, SessionOptions(cycles=3, out=tmp_path / f"{n}"))
        rmse.append(analyze_files([o.path for o in res.outcomes])["pooled"]["tracking"]["rmse_n"])
    assert abs(rmse[1] - rmse[0]) / rmse[0] < 0.02
