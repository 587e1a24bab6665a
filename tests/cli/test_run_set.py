"""``exo run-trial --set KEY=VALUE``: protocol overrides for one run (TOML values), validated like
the file: a bad key or value is one sentence and exit status 2, before anything runs."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.errors import ConfigError
from exo_cli.protocol.overrides import parse_assignments

PROTOCOL = Path(__file__).resolve().parents[2] / "protocols" / "stoop-8s.toml"


def test_values_are_read_as_toml() -> None:
    got = parse_assignments(["timing.rest_s=10", "timing.block_cycles = 50", "a.b=true", 'c.d="sine"', "e.f=sine"])
    assert got == {"timing.rest_s": 10, "timing.block_cycles": 50, "a.b": True, "c.d": "sine", "e.f": "sine"}
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_assignments(["timing.rest_s"])


@pytest.mark.parametrize(
    ("sets", "words"),
    [
        (["timing.block_cycles=5"], "timing.block_cycles and timing.rest_s go together"),
        (["timing.block_cycles=5", "timing.rest_s=3"], "timing.rest_s must be at least 6.5 s"),
        (["timing.bogus=1"], "bogus"),
        (["controller.pid.min_tension_n=3"], "min_tension_n must be above safety.slack_force_n"),
        (["timing.rest_s"], "KEY=VALUE"),
        # every subject of the bundled protocol sets its own IMU mounting: the protocol-level key
        # ran as if it were not given (the file kept each subject's own, 0.017 rad for S1)
        (
            ["plant.imu.mount_offset_rad=0.15"],
            "'plant.imu.mount_offset_rad' would change nothing: every subject (S1, S2, S3) sets its own; "
            "set 'subjects.*.plant.imu.mount_offset_rad'",
        ),
    ],
)
def test_bad_overrides_are_one_sentence_and_exit_2(sets: list[str], words: str, tmp_path: Path) -> None:
    args = ["run-trial", str(PROTOCOL), "-s", "S1", "--cycles", "10", "-o", str(tmp_path), "-q"]
    for s in sets:
        args += ["--set", s]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2, res.output
    assert words in res.output and "Traceback" not in res.output
    assert not list(tmp_path.iterdir())


def test_a_protocol_level_plant_key_applies_where_no_subject_sets_it_again() -> None:
    """The refusal is only for a key every subject sets again: one that no subject sets (the
    load-cell zero), or that only some do, is every other subject's, as before."""
    from exo_cli.protocol import load_protocol
    from exo_cli.protocol.overrides import apply_overrides

    proto = load_protocol(PROTOCOL, {"plant.load_cell.offset_n": 4.0, "subjects.*.plant.imu.mount_offset_rad": 0.1})
    assert {p.load_cell.offset_n for p in proto.sim_params.values()} == {4.0}
    assert {p.imu.mount_offset_rad for p in proto.sim_params.values()} == {0.1}
    table = {"plant": {}, "subjects": [{"id": "A", "plant": {"cable": {"mu": 0.2}}}, {"id": "B"}]}
    got = apply_overrides(table, {"plant.cable.mu": 0.1})
    assert got["plant"]["cable"]["mu"] == 0.1 and got["subjects"][0]["plant"]["cable"]["mu"] == 0.2
    with pytest.raises(ConfigError, match="every subject \\(A\\) sets its own"):
        apply_overrides({"subjects": [{"id": "A", "plant": {"cable": {"mu": 0.2}}}]}, {"plant.cable.mu": 0.1})


def test_a_plant_key_a_running_subject_sets_itself_is_refused() -> None:
    """run-trial knows which subjects run: a protocol-level plant key that one of them sets itself
    would not change for it (the sweep's rule), so it is refused; the others' runs take it."""
    from exo_cli.protocol.overrides import check_subjects_take
    from exo_cli.protocol.schema import Subject

    own, bare = Subject(id="S1", plant={"cable": {"mu": 0.2}}), Subject(id="S2")
    with pytest.raises(ConfigError, match=r"subject S1 sets cable\.mu itself .* set 'subjects\.\*\.plant\.cable\.mu'"):
        check_subjects_take({"plant.cable.mu": 0.1}, [own, bare])
    check_subjects_take({"plant.cable.mu": 0.1}, [bare])
    check_subjects_take({"plant.cable.stiffness_n_per_m": 5e4, "subjects.*.plant.cable.mu": 0.1}, [own, bare])
