"""The session's trial files on fixed seeds hold the same data as when the digests below were
taken (before session._run was split into named steps, issue #31): every dataset and attribute of
the groups listed, for three subjects closed loop with a load-cell re-zero between blocks, and open
loop, where two of them are stopped by the supervisor.

The protocol is a frozen copy (tests/run/data/), so that edits of protocols/stoop-8s.toml do not
move it; new datasets (e.g. /streams) are outside the digest, and so is ``config_json`` (it lists
every parameter of the schema and of the simulated plant, which grow). A deliberate change of what
a trial file holds changes a digest: print the new ones with ``EXO_PRINT_DIGESTS=1`` and replace
them here, saying why in the commit."""

from __future__ import annotations

import os
from pathlib import Path

from trial_digest import VOLATILE, trial_digest

from exo_cli.protocol import load_protocol
from exo_cli.run.session import SessionOptions, run_session

PROTOCOL = Path(__file__).parent / "data" / "stoop-8s-frozen.toml"
SIGNALS = "current_ref cycle drive_mode force force_ref motor_current motor_position motor_velocity phase time"
TRUTH = "cable_position_exo cable_position_motor friction_state motor_torque tension_exo tension_motor trunk_angle"
OBJECTS = [
    "events",
    "signals",
    *(f"signals/{n}" for n in (*SIGNALS.split(), "trunk_acceleration", "trunk_angle", "trunk_velocity")),
    "tare",
    "truth",
    *(f"truth/{n}" for n in TRUTH.split()),
]

#: (mode, subject) -> (status, rows, digest), taken at commit d1c1b46 (before the split)
EXPECTED = {
    ("closed-loop", "S1"): (
        "complete",
        26000,
        "081bcc0f79341e0f4128a4294e05bfc4a4245a69073d117b828d4a54b336d7a4",
    ),
    ("closed-loop", "S2"): (
        "complete",
        26000,
        "4ac6c2fd352a5eb0f21c6e5330898ff96386bc9a3d2caceddcbe80aac50a25b7",
    ),
    ("closed-loop", "S3"): (
        "complete",
        26000,
        "c550e8be6c76dc015ed732ca06bbe75a25228d48261c739229b3197e667a74db",
    ),
    ("open-loop", "S1"): (
        "complete",
        26000,
        "043297162413b7ddad7923a95ee66c3963cc57c2a3c3b9bc392da659c654b226",
    ),
    ("open-loop", "S2"): (
        "aborted",
        4250,
        "7487dff5457ea684e11aaa1f31fbb0227828968ff602d253b0a99d943fa8032d",
    ),
    ("open-loop", "S3"): (
        "aborted",
        19981,
        "93dfbd1029ebdb92ec59a4c31634ebd1022a65184efac230a991a6c3e29401ee",
    ),
}


def digests(out: Path) -> dict[tuple[str, str], tuple[str, int, str]]:
    proto = load_protocol(PROTOCOL, {"timing.block_cycles": 1, "timing.rest_s": 7.0})
    found = {}
    for mode in ("closed-loop", "open-loop"):
        res = run_session(proto, proto.subjects, SessionOptions(mode=mode, cycles=2, out=out / mode, seed=3))
        for o in res.outcomes:
            digest = trial_digest(o.path, skip_attrs=VOLATILE | {"config_json"}, only=OBJECTS)
            found[(mode, o.subject)] = (o.status, o.rows, digest)
    return found


def test_trial_files_are_unchanged(tmp_path: Path) -> None:
    found = digests(tmp_path)
    if os.environ.get("EXO_PRINT_DIGESTS"):
        print({k: v for k, v in sorted(found.items())})
    assert found == EXPECTED


def test_the_digest_sees_a_change(tmp_path: Path) -> None:
    """One changed sample changes the digest (it reads the data, not the file's bytes)."""
    import h5py

    proto = load_protocol(PROTOCOL)
    res = run_session(proto, [proto.subject("S1")], SessionOptions(cycles=1, out=tmp_path, seed=3))
    path = res.outcomes[0].path
    before = trial_digest(path, only=OBJECTS)
    with h5py.File(path, "r+") as f:
        f["signals/force"][100] += 1e-9
    assert trial_digest(path, only=OBJECTS) != before
    with h5py.File(path, "r+") as f:
        f["signals/force"][100] -= 1e-9
        f.attrs["subject"] = "S9"
    assert trial_digest(path, only=OBJECTS) != before
