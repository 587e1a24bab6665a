"""exo study run --plant rig on the emulated rig (python-can's virtual bus, in this process):
the operator is asked before each trial (answers from a file), ready runs the trial in real
time on the rig path and closes the drive, skip records its reason. Real time: EXO_HEAVY=1."""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import h5py
import pytest
from study_fixtures import PROTOCOL
from typer.testing import CliRunner

from exo_cli.cli.main import app

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "rig"))
pytestmark = [
    pytest.mark.skipif(not os.environ.get("EXO_HEAVY"), reason="real time on the emulated rig: set EXO_HEAVY=1"),
    pytest.mark.skipif(not sys.platform.startswith("linux"), reason="pseudo-terminals"),
]
runner = CliRunner()


def test_study_on_the_emulated_rig(tmp_path: Path) -> None:
    from rig_harness import E2E_TIMING, RELAXED_LIMITS, RELAXED_TRIAL_SAFETY, RELAXED_WATCHDOG_S, emulated_rig

    from exo_cli.protocol import load_protocol

    shutil.copy(PROTOCOL, tmp_path / "stoop-8s.toml")
    sets = ", ".join(f'"timing.{k}" = {v!r}' for k, v in E2E_TIMING.items())
    sets += ", " + ", ".join(f'"safety.{k}" = {v!r}' for k, v in RELAXED_TRIAL_SAFETY.items())
    (tmp_path / "study.toml").write_text(
        'schema = "exo-study/1"\nname = "rig"\nprotocol = "stoop-8s.toml"\nsubjects = ["P01"]\n'
        '[order]\ndesign = "fixed"\nrest_s = 0.0\n'
        f'[[conditions]]\nid = "full"\nset = {{ {sets} }}\n'
        f'[[conditions]]\nid = "off"\nset = {{ "controller.impedance.stiffness_n" = 0.0, {sets} }}\n'
    )
    S = tmp_path / "S"
    assert runner.invoke(app, ["study", "init", str(tmp_path / "study.toml"), "--out", str(S)]).exit_code == 0
    proto = load_protocol(PROTOCOL)
    answers = tmp_path / "answers.txt"
    answers.write_text("ready\nready\nready\nskip the wearer asked for a break\n")
    with emulated_rig(
        tmp_path, proto, proto.subject("S1"), limits=RELAXED_LIMITS, watchdog_s=RELAXED_WATCHDOG_S
    ) as rig:
        r = runner.invoke(
            app, ["study", "run", str(S), "--plant", "rig", "--rig", str(rig.rig_path), "--answers", str(answers)]
        )
    # a freeze of this VM can trip the rig's timeouts (the supervisor stops the trial: what it is
    # for); the runner keeps every stopped file, repeats the row as the next run, and after three
    # stops leaves it for the operator (exit 3)
    assert r.exit_code in (0, 3), r.output
    assert "next: P01 session 1, trial 1: condition full" in r.output
    files = sorted((S / "sub-P01" / "ses-1").glob("*acq-full*_exo.h5"))
    assert files, r.output
    runs = []
    for path in files:
        with h5py.File(path, "r") as f:
            assert f.attrs["plant"] == "rig" and f.attrs["condition"] == "full" and f.attrs["study"] == "rig"
            assert f.attrs["status"] in ("complete", "aborted")
            runs.append(int(f.attrs["run"]))
    assert sorted(runs) == list(range(1, len(files) + 1))
    dec = (S / "decisions.tsv").read_text()
    assert "P01:1:0\tP01\tready" in dec
    if r.exit_code == 3:
        assert "row P01:1:0 stopped 3 times" in r.output and len(files) == 3
    else:
        assert "P01:1:1\tP01\tskip\tthe wearer asked for a break" in dec or "P01:1:1" in r.output
