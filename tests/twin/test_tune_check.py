"""Tuning on a twin, checked before it is written (design/digital-twin.md; issue 25): the
recorded trial is replayed on the twin at its estimate and the ends of its intervals with the
protocol's gains and the new ones; gains predicted worse are not written unless asked."""

from __future__ import annotations

import re
from pathlib import Path

from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.twin.plantfile import load_plant_file
from exo_cli.twin.recovery import as_rig_recording

runner = CliRunner()
#: issue 25's soft plant: a softer brace-tissue interface, more sheath friction, a slower CAN link
SOFT = (
    'schema = "exo-plant/1"\n\n[plant]\ninterface.stiffness_scale = 0.5\ncable.mu = 0.17\ndrive.can_delay_s = 0.002\n'
)


def _ok(args: list[str]) -> str:
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    return res.output


def _rmse(output: str) -> float:
    m = re.search(r"RMS tracking error ([0-9.]+) N", output)
    assert m is not None, output
    return float(m.group(1))


def test_a_soft_plants_rig_recording_identified_tuned_and_run_again(protocol_path: Path, tmp_path: Path) -> None:
    """Issue 25's chain on a short trial of its soft plant: the load cell identified inside
    design/plant.md's range with an interval within a factor of 2 (it was 2.3 Hz [0.5, 10.9]),
    the tuned gains checked on the twin, and a new trial with them at least 20 % better (never
    above 1.05 x) than with the protocol's gains."""
    hidden = tmp_path / "soft.toml"
    hidden.write_text(SOFT)
    run = ["run-trial", str(protocol_path), "-s", "S1", "--cycles", "4", "-q", "--plant-params", str(hidden)]
    _ok([*run, "--seed", "5", "-o", str(tmp_path / "rec")])
    rec = as_rig_recording(next((tmp_path / "rec").glob("*.h5")), tmp_path / "S1_rig.h5")
    twin = tmp_path / "twin.toml"
    _ok(["identify", str(rec), "--out", str(twin), "--refine", "0"])
    lp = load_plant_file(twin).parameters["load_cell.lowpass_hz"]
    assert lp.ci95_low is not None and lp.ci95_high is not None, lp
    assert 20.0 <= lp.estimate <= 50.0 and lp.ci95_high / lp.ci95_low <= 2.0, lp
    tuned = tmp_path / "tuned.toml"
    out = _ok(["tune", "--plant-params", str(twin), "--protocol", str(protocol_path), "--out", str(tuned)])
    assert "checked by replaying S1_rig.h5" in out and "predicted better than the protocol's" in out
    again = [*run, "--seed", "9"]
    before = _rmse(_ok([*again, "-o", str(tmp_path / "before")]))
    protocol_tuned = tmp_path / "run_tuned.toml"  # the tuned copy, run as written
    protocol_tuned.write_text(tuned.read_text())
    after = _rmse(
        _ok(["run-trial", str(protocol_tuned), *again[2:], "-o", str(tmp_path / "after")])  # same options
    )
    assert after <= 0.8 * before, (before, after)


def test_gains_predicted_worse_are_not_written_unless_asked(protocol_path: Path, tmp_path: Path) -> None:
    """A protocol whose gains are twice the rule's, on a nominal twin: the rule's are predicted
    worse in the replay; nothing is written, one sentence says so (exit 3); with
    --write-even-if-worse the file is written and the output says it is worse."""
    text = protocol_path.read_text()
    text = re.sub(r"(?m)^kp_rad_s_per_n = .*$", "kp_rad_s_per_n = 2.2", text)
    text = re.sub(r"(?m)^ki_rad_s2_per_n = .*$", "ki_rad_s2_per_n = 14.0", text)
    high = tmp_path / "high.toml"
    high.write_text(text)
    plant = tmp_path / "nominal.toml"
    plant.write_text('schema = "exo-plant/1"\n\n[plant]\ninterface.stiffness_scale = 1.0\n')
    out = tmp_path / "tuned.toml"
    args = ["tune", "--plant-params", str(plant), "--protocol", str(high), "--out", str(out)]
    res = runner.invoke(app, args)
    assert res.exit_code == 3, res.output
    assert not out.exists()
    assert "a simulated 2-cycle trial of high.toml on the twin" in res.output  # no recording named
    assert "predicted worse than the protocol's" in res.output
    said = [line for line in res.output.splitlines() if "not written" in line]
    assert len(said) == 1 and "--write-even-if-worse" in said[0] and "Traceback" not in res.output
    forced = runner.invoke(app, [*args, "--write-even-if-worse"])
    assert forced.exit_code == 0, forced.output
    assert out.exists() and "written as asked (--write-even-if-worse)" in forced.output
