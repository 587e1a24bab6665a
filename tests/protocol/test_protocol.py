"""Protocol files: the bundled one is the paper's; bad ones give one sentence naming the file and
the key path, exit status 2, no traceback."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.errors import ConfigError
from exo_cli.protocol import load_protocol


def test_bundled_protocol_is_the_papers(protocol_path: Path) -> None:
    p = load_protocol(protocol_path)
    t = p.body.timing
    assert (t.flexion_s, t.extension_s, t.cycles, t.rate_hz) == (4.0, 4.0, 10, 1000.0)
    assert p.body.load_kg == 15.0
    assert [s.id for s in p.subjects] == ["S1", "S2", "S3"]
    j, b, k = p.body.controller.impedance.force_gains()
    assert (j, b, k) == (0.0, 20.0, 200.0)
    assert p.body.controller.impedance.stiffness_profile == "sine"
    # each subject has its own body and motion within design/plant.md's ranges
    for s in p.subjects:
        assert 90 <= math.degrees(s.motion.peak_angle_rad) <= 112
        assert 3 <= math.degrees(s.motion.peak_angle_sd_rad) <= 5
        assert 0.1 <= s.motion.cycle_time_sd_s <= 0.3
        sim = p.sim_params[s.id]
        assert 0.5 <= sim.interface.stiffness_scale <= 2.0
        assert 0.4 <= sim.interface.bending_ratio <= 0.8
    assert len({p.sim_params[s.id].cable.sheath_bend_rad for s in p.subjects}) == 3


BAD = [
    ("bad TOML", lambda t: t + "\n[timing\n", "not valid TOML"),
    (
        "unknown key",
        lambda t: t.replace("cycles = 10 ", "cycles = 10\ncycels = 3 "),
        "timing.cycels is not a known key",
    ),
    ("wrong type", lambda t: t.replace("cycles = 10 ", 'cycles = "ten" '), "timing.cycles must be an integer"),
    ("zero cycles", lambda t: t.replace("cycles = 10 ", "cycles = 0 "), "timing.cycles must be at least 1"),
    (
        "negative rate",
        lambda t: t.replace("rate_hz = 1000.0 ", "rate_hz = -5.0 "),
        "timing.rate_hz must be at least 100",
    ),
    (
        "non-finite gain",
        lambda t: t.replace("kp_rad_s_per_n = 1.108", "kp_rad_s_per_n = nan"),
        "controller.pid.kp_rad_s_per_n must be a finite number",
    ),
    (
        "infinite gain",
        lambda t: t.replace("ki_rad_s2_per_n = 7.449", "ki_rad_s2_per_n = inf"),
        "controller.pid.ki_rad_s2_per_n must be a finite number",
    ),
    ("bad mode", lambda t: t.replace('mode = "closed-loop"', 'mode = "fast"'), "controller.mode must be one of"),
    (
        "bad plant key",
        lambda t: t.replace("[plant]\n", "[plant]\ncable = { muu = 0.2 }\n"),
        "plant.cable.muu is not a known key",
    ),
    (
        "bad subject plant",
        lambda t: t.replace("stiffness_scale = 0.8", "stiffness_scale = -1.0"),
        "subjects[0].plant.interface.stiffness_scale must be at least 0.1",
    ),
    (
        "bad subject motion",
        lambda t: t.replace("bottom_fraction = 0.44", "bottom_fraction = 2.0"),
        "subjects[0].motion.bottom_fraction must be less than 0.9",
    ),
    ("empty subject list", lambda t: t.split("[[subjects]]")[0], "subjects is empty"),
    ("duplicate subject", lambda t: t.replace('id = "S2"', 'id = "S1"'), "duplicate id 'S1'"),
    (
        "both impedance forms",
        lambda t: t.replace("stiffness_n = 200.0", "stiffness_n = 200.0\nstiffness_nm = 6.0"),
        "not both",
    ),
    (
        "torque form without r1",
        lambda t: (
            t.replace("stiffness_n = 200.0", "stiffness_nm = 6.0")
            .replace("damping_n_s_per_rad = 20.0", "")
            .replace("inertia_n_s2_per_rad = 0.0", "")
        ),
        "r1_m is missing",
    ),
    (
        "limit below reference clamp",
        lambda t: t.replace("max_force_n = 300.0", "max_force_n = 200.0"),
        "force_ref_limit_n must not exceed",
    ),
    ("missing name", lambda t: t.replace('name = "stoop-8s"', ""), "name is missing"),
]


@pytest.mark.parametrize(("case", "mutate", "expected"), BAD, ids=[b[0] for b in BAD])
def test_bad_protocol_is_one_sentence(tmp_path: Path, protocol_path: Path, case: str, mutate, expected: str) -> None:  # type: ignore[no-untyped-def]
    bad = tmp_path / "bad.toml"
    bad.write_text(mutate(protocol_path.read_text()))
    with pytest.raises(ConfigError) as err:
        load_protocol(bad)
    msg = str(err.value)
    assert msg.startswith(str(bad)), msg
    assert expected in msg, msg
    assert "\n" not in msg
    assert err.value.exit_code == 2


def test_bad_protocol_on_the_command_line(tmp_path: Path, protocol_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(protocol_path.read_text().replace("cycles = 10 ", 'cycles = "x" '))
    res = CliRunner().invoke(app, ["run-trial", str(bad), "--out", str(tmp_path / "o"), "-q"])
    assert res.exit_code == 2
    assert "timing.cycles must be an integer" in res.output
    assert "Traceback" not in res.output
    assert not (tmp_path / "o").exists()


def test_missing_protocol_file(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["run-trial", str(tmp_path / "nope.toml"), "-q"])
    assert res.exit_code == 2
    assert "no such protocol file" in res.output


def test_unknown_subject(protocol_path: Path, tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["run-trial", str(protocol_path), "--subject", "S9", "-q", "--out", str(tmp_path)])
    assert res.exit_code == 2
    assert "no subject 'S9'" in res.output


def test_dotted_overrides(protocol_path: Path) -> None:
    p = load_protocol(
        protocol_path, overrides={"plant.cable.mu": 0.2, "subjects.S2.motion.pause_s": 0.5, "timing.cycles": 2}
    )
    assert p.body.timing.cycles == 2
    assert all(p.sim_params[s.id].cable.mu == 0.2 for s in p.subjects)
    assert p.subject("S2").motion.pause_s == 0.5 and p.subject("S1").motion.pause_s == 0.0
    with pytest.raises(ConfigError, match="no subject 'S7'"):
        load_protocol(protocol_path, overrides={"subjects.S7.motion.pause_s": 1.0})
