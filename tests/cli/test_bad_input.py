"""Bad input, everywhere (issue 6): each case gives one sentence naming the file and the field,
a non-zero exit status, no traceback, and nothing already on disk changed. One table."""

from __future__ import annotations

import hashlib
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import h5py
import pytest
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.protocol import load_protocol
from exo_cli.run.session import SessionOptions, run_session

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "protocols" / "stoop-8s.toml"


@pytest.fixture(scope="module")
def good_trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("good")
    proto = load_protocol(PROTOCOL)
    res = run_session(proto, [proto.subject("S1")], SessionOptions(cycles=1, out=out))
    return res.outcomes[0].path


@dataclass
class Case:
    id: str
    #: builds the inputs in the folder, returns the command line ({d} is the folder)
    setup: Callable[[Path, Path], list[str]]
    expect: str  #: words the one sentence must contain ({d} is the folder)
    code: int | None = None  #: exact exit status, when it is fixed


def protocol_with(change: Callable[[str], str]) -> Callable[[Path, Path], list[str]]:
    def setup(d: Path, _trial: Path) -> list[str]:
        (d / "p.toml").write_text(change(PROTOCOL.read_text()))
        return ["run-trial", str(d / "p.toml"), "--out", str(d / "out"), "-q"]

    return setup


def trial_with(change: Callable[[h5py.File], None]) -> Callable[[Path, Path], list[str]]:
    def setup(d: Path, trial: Path) -> list[str]:
        shutil.copy(trial, d / "t.h5")
        with h5py.File(d / "t.h5", "r+") as f:
            change(f)
        return ["analyze", str(d / "t.h5")]

    return setup


def raw_file(content: bytes, name: str = "t.h5") -> Callable[[Path, Path], list[str]]:
    def setup(d: Path, _trial: Path) -> list[str]:
        (d / name).write_bytes(content)
        return ["analyze", str(d / name)]

    return setup


def truncated(d: Path, trial: Path) -> list[str]:
    data = trial.read_bytes()
    (d / "t.h5").write_bytes(data[: len(data) // 3])
    return ["analyze", str(d / "t.h5")]


def other_hdf5(d: Path, _trial: Path) -> list[str]:
    with h5py.File(d / "t.h5", "w") as f:
        f["x"] = [1, 2, 3]
    return ["analyze", str(d / "t.h5")]


def shorter(f: h5py.File) -> None:
    ds = f["signals/force"]
    ds.resize((ds.shape[0] - 10,))


def strings_for_numbers(f: h5py.File) -> None:
    """A broken logger's force column: its numbers written as text."""
    text = f["signals/force"][()].astype("S8")
    del f["signals/force"]
    f["signals/force"] = text


def existing_output(d: Path, trial: Path) -> list[str]:
    shutil.copy(trial, d / trial.name)
    return ["run-trial", str(PROTOCOL), "-s", "S1", "--cycles", "1", "--out", str(d), "-q"]


def existing_csv(d: Path, trial: Path) -> list[str]:
    (d / "cycles.csv").write_text("keep me\n")
    return ["analyze", str(trial), "--csv", str(d / "cycles.csv")]


def existing_figure(d: Path, trial: Path) -> list[str]:
    (d / "figs").mkdir()
    (d / "figs" / "fig12.png").write_bytes(b"keep me")
    return ["plot-figures", str(trial), "--out", str(d / "figs"), "--only", "fig12", "--format", "png"]


def out_is_a_file(d: Path, _trial: Path) -> list[str]:
    (d / "afile").write_text("x")
    return ["run-trial", str(PROTOCOL), "-s", "S1", "--cycles", "1", "--out", str(d / "afile"), "-q"]


def reproduce_into_full_folder(d: Path, _trial: Path) -> list[str]:
    (d / "rep").mkdir()
    (d / "rep" / "notes.txt").write_text("mine")
    return ["reproduce", "--out", str(d / "rep"), "-q"]


RIG_OK = (
    '[can]\ninterface = "virtual"\nchannel = "exo-bad-input"\nbitrate = 1000000\n'
    '[imu]\nport = "/dev/null"\nbaudrate = 921600\n'
    "[limits]\nmax_force_n = 250.0\ndrive_timeout_s = 0.010\nimu_timeout_s = 0.020\n"
)


def rig_file(text: str) -> Callable[[Path, Path], list[str]]:
    def setup(d: Path, _trial: Path) -> list[str]:
        (d / "rig.toml").write_text(text)
        return [
            "run-trial",
            str(PROTOCOL),
            "-s",
            "S1",
            "--plant",
            "rig",
            "--rig",
            str(d / "rig.toml"),
            "-q",
            "--out",
            str(d / "o"),
        ]

    return setup


LIVE_WRITER = """
import sys, time
import numpy as np
from exo_cli.analysis.synthetic import SyntheticSpec, synthetic_attrs, synthetic_signals
from exo_cli.trial.writer import TrialWriter
spec = SyntheticSpec(cycles=2)
sig = synthetic_signals(spec)
sig["drive_mode"] = np.ones(len(sig["time"]), dtype=np.int8)
attrs = {k: v for k, v in synthetic_attrs(spec).items() if k not in ("schema", "status", "abort_reason")}
w = TrialWriter(sys.argv[1], attrs, truth=False, timing=False)
w.append({"signals": {k: v[: len(v) // 3] for k, v in sig.items()}})
w.flush()
print("ready", flush=True)
time.sleep(60)
"""


def file_being_written(d: Path, _trial: Path) -> list[str]:
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-c", LIVE_WRITER, str(d / "live.h5")], stdout=subprocess.PIPE)
    assert proc.stdout is not None and proc.stdout.readline().strip() == b"ready"
    _LIVE.append(proc)
    return ["analyze", str(d / "live.h5")]


_LIVE: list[object] = []


CASES = [
    # --- protocol files
    Case("protocol-bad-toml", protocol_with(lambda t: t + "\n[timing\n"), "not valid TOML", 2),
    Case(
        "protocol-unknown-key",
        protocol_with(lambda t: t.replace("cycles = 10 ", "cycles = 10\nrepeats = 3 ")),
        "timing.repeats is not a known key",
        2,
    ),
    Case("protocol-missing-key", protocol_with(lambda t: t.replace('name = "stoop-8s"', "")), "name is missing", 2),
    Case(
        "protocol-wrong-type",
        protocol_with(lambda t: t.replace("load_kg = 15.0", 'load_kg = "heavy"')),
        "load_kg must be a number",
        2,
    ),
    Case(
        "protocol-negative-count",
        protocol_with(lambda t: t.replace("cycles = 10 ", "cycles = -2 ")),
        "timing.cycles must be at least 1",
        2,
    ),
    Case(
        "protocol-zero-rate",
        protocol_with(lambda t: t.replace("rate_hz = 1000.0 ", "rate_hz = 0.0 ")),
        "timing.rate_hz must be at least 100",
        2,
    ),
    Case(
        "protocol-non-finite-gain",
        protocol_with(lambda t: t.replace("kp_rad_s_per_n = 1.108", "kp_rad_s_per_n = nan")),
        "controller.pid.kp_rad_s_per_n must be a finite number",
        2,
    ),
    Case("protocol-empty-subjects", protocol_with(lambda t: t.split("[[subjects]]")[0]), "subjects is empty", 2),
    Case("protocol-duplicate-subject", protocol_with(lambda t: t.replace('id = "S3"', 'id = "S1"')), "duplicate id", 2),
    Case(
        "protocol-bad-plant-value",
        protocol_with(lambda t: t.replace("sheath_bend_rad = 2.8", "sheath_bend_rad = -1.0")),
        "subjects[0].plant.cable.sheath_bend_rad must be at least 0",
        2,
    ),
    Case(
        "protocol-not-utf8",
        lambda d, _t: (d / "p.toml").write_bytes(b"\xff\xfe\x00bad") and ["run-trial", str(d / "p.toml"), "-q"],
        "not a text file",
        2,
    ),
    Case("protocol-missing-file", lambda d, _t: ["run-trial", str(d / "nope.toml"), "-q"], "no such protocol file", 2),
    Case("protocol-is-a-folder", lambda d, _t: ["run-trial", str(d), "-q"], "is a folder", 2),
    Case(
        "protocol-unknown-subject",
        lambda d, _t: ["run-trial", str(PROTOCOL), "-s", "S9", "-q", "--out", str(d / "o")],
        "no subject 'S9'",
        2,
    ),
    # --- trial files
    Case("trial-not-hdf5", raw_file(b"time,force\n0,1\n"), "not an HDF5 file"),
    Case("trial-empty-file", raw_file(b""), "the file is empty"),
    Case("trial-truncated", truncated, "t.h5"),
    Case("trial-other-hdf5", other_hdf5, "without a 'schema' attribute"),
    Case("trial-newer-schema", trial_with(lambda f: f.attrs.__setitem__("schema", "exo-trial/2")), "newer schema"),
    Case("trial-missing-dataset", trial_with(lambda f: f.__delitem__("signals/force")), "'/signals/force' is missing"),
    Case("trial-extra-short-dataset", trial_with(shorter), "unequal length"),
    Case("trial-text-for-numbers", trial_with(strings_for_numbers), "'/signals/force' holds |S8 values, not numbers"),
    Case("trial-missing-attribute", trial_with(lambda f: f.attrs.__delitem__("rate_hz")), "'rate_hz' is missing"),
    Case("trial-bad-status", trial_with(lambda f: f.attrs.__setitem__("status", "finished")), "'status'"),
    Case("analyze-missing-path", lambda d, _t: ["analyze", str(d / "nothing.h5")], "nothing.h5"),
    # --- command-line mistakes
    Case("run-existing-output", existing_output, "exists; use --force", 1),
    Case("run-out-is-a-file", out_is_a_file, "afile"),
    Case("analyze-existing-csv", existing_csv, "cycles.csv"),
    Case("plot-existing-figure", existing_figure, "fig12.png"),
    Case(
        "plot-unknown-figure",
        lambda d, t: ["plot-figures", str(t), "--out", str(d / "f"), "--only", "fig99"],
        "unknown figure 'fig99'",
        2,
    ),
    Case(
        "run-bad-fault-syntax",
        lambda d, _t: ["run-trial", str(PROTOCOL), "-s", "S1", "--fault", "imu", "-q", "--out", str(d / "o")],
        "KIND@TIME",
        2,
    ),
    Case(
        "run-unknown-fault",
        lambda d, _t: ["run-trial", str(PROTOCOL), "-s", "S1", "--fault", "gremlin@1", "-q", "--out", str(d / "o")],
        "unknown fault 'gremlin'",
        2,
    ),
    Case(
        "run-rig-without-plant-rig",
        lambda d, _t: ["run-trial", str(PROTOCOL), "-s", "S1", "--rig", str(d / "r.toml"), "-q", "--out", str(d / "o")],
        "--rig is only used with --plant rig",
        2,
    ),
    Case(
        "run-plant-rig-without-rig",
        lambda d, _t: ["run-trial", str(PROTOCOL), "-s", "S1", "--plant", "rig", "-q", "--out", str(d / "o")],
        "--plant rig needs --rig",
        2,
    ),
    Case("reproduce-into-full-folder", reproduce_into_full_folder, "not empty; use --force"),
    Case("trial-still-being-written", file_being_written, "no complete cycle"),
    # --- rig files
    Case("rig-bad-toml", rig_file("[can\n"), "not valid TOML", 2),
    Case(
        "rig-unknown-key",
        rig_file(RIG_OK.replace("bitrate = 1000000", "bitrate = 1000000\nspeed = 3")),
        "can.speed is not a known key",
        2,
    ),
    Case(
        "rig-wrong-type",
        rig_file(RIG_OK.replace("bitrate = 1000000", 'bitrate = "fast"')),
        "can.bitrate must be an integer",
        2,
    ),
    Case(
        "rig-negative-timeout",
        rig_file(RIG_OK.replace("drive_timeout_s = 0.010", "drive_timeout_s = -0.01")),
        "limits.drive_timeout_s must be greater than 0",
        2,
    ),
    Case(
        "rig-missing-file",
        lambda d, _t: ["run-trial", str(PROTOCOL), "-s", "S1", "--plant", "rig", "--rig", str(d / "none.toml"), "-q"],
        "none.toml",
        2,
    ),
    Case(
        "rig-imu-port-missing",
        rig_file(RIG_OK.replace("/dev/null", "/dev/exo-no-such-tty")),
        "cannot open the IMU port /dev/exo-no-such-tty",
    ),
]


def snapshot(d: Path) -> dict[str, str]:
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() for p in d.rglob("*") if p.is_file()}


def test_the_table_is_large_enough() -> None:
    assert len(CASES) >= 30
    assert len({c.id for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, tmp_path: Path, good_trial: Path) -> None:
    argv = case.setup(tmp_path, good_trial)
    before = snapshot(tmp_path)
    trial_before = hashlib.sha256(good_trial.read_bytes()).hexdigest()
    res = CliRunner().invoke(app, argv)
    out = res.output
    assert res.exit_code != 0, out
    if case.code is not None:
        assert res.exit_code == case.code, out
    assert "Traceback" not in out
    assert not isinstance(res.exception, (AttributeError, KeyError, TypeError, ValueError, IndexError)), res.exception
    errors = [line for line in out.splitlines() if line.startswith("error:")]
    assert errors, out
    assert any(case.expect.format(d=tmp_path) in line for line in errors), out
    assert all(len(line) < 400 for line in errors)
    after = snapshot(tmp_path)
    for name, digest in before.items():
        assert after.get(name) == digest, f"{name} changed"
    assert hashlib.sha256(good_trial.read_bytes()).hexdigest() == trial_before
    for proc in _LIVE:
        proc.kill()  # type: ignore[attr-defined]
    _LIVE.clear()
