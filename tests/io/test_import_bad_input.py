"""Bad input to ``exo import`` and ``exo export`` (issue 16): one sentence naming the file and the
column or key, exit status 2 (1 for an existing output or a file that is not a trial), no
traceback, and nothing written: the folder holds exactly what it held before. One table."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.io
from typer.testing import CliRunner

from exo_cli.analysis.synthetic import SyntheticSpec, synthetic_signals
from exo_cli.cli.main import app

MAP = """
[source]
format = "csv"

[time]
column = "t_ms"
unit = "ms"
rate_hz = 1000.0

[attrs]
subject = "P01"
load_kg = 15.0
control_mode = "closed-loop"

[signals.trunk_angle]
column = "angle_deg"
unit = "deg"

[signals.force]
column = "cell_V"
unit = "V"
gain = 100.0
offset = 0.01

[signals.force_ref]
column = "fref_N"
unit = "N"

[signals.motor_current]
column = "i_mA"
unit = "mA"

[cycles]
high_rad = 0.5
low_rad = 0.1
min_duration_s = 2.0
"""


def recording(cycles: int = 2) -> pd.DataFrame:
    s = synthetic_signals(SyntheticSpec(cycles=cycles, seed=1))
    return pd.DataFrame(
        {
            "t_ms": s["time"] * 1e3,
            "angle_deg": np.degrees(s["trunk_angle"]),
            "cell_V": s["force"] / 100.0 + 0.01,
            "fref_N": s["force_ref"],
            "i_mA": s["motor_current"] * 1e3,
        }
    )


@dataclass
class Case:
    id: str
    #: builds the inputs in the folder, returns the command line
    setup: Callable[[Path], list[str]]
    expect: tuple[str, ...]  #: words the one sentence must contain
    code: int = 2


def csv_case(
    change_frame: Callable[[pd.DataFrame], pd.DataFrame] = lambda f: f,
    change_map: Callable[[str], str] = lambda m: m,
    text: Callable[[str], str] = lambda t: t,
) -> Callable[[Path], list[str]]:
    def setup(d: Path) -> list[str]:
        frame = change_frame(recording())
        (d / "rec.csv").write_text(text(frame.to_csv(index=False)))
        (d / "map.toml").write_text(change_map(MAP))
        return ["import", str(d / "rec.csv"), "--map", str(d / "map.toml"), "--out", str(d / "out.h5")]

    return setup


def mat_case(variables: Callable[[pd.DataFrame], dict[str, object]], map_text: str) -> Callable[[Path], list[str]]:
    def setup(d: Path) -> list[str]:
        scipy.io.savemat(d / "rec.mat", variables(recording()))
        (d / "map.toml").write_text(map_text)
        return ["import", str(d / "rec.mat"), "--map", str(d / "map.toml"), "--out", str(d / "out.h5")]

    return setup


def _set(frame: pd.DataFrame, rows: slice | list[int], col: str, value: object) -> pd.DataFrame:
    frame = frame.astype({col: object}) if not isinstance(value, float) else frame
    frame.loc[frame.index[rows], col] = value
    return frame


def backwards(f: pd.DataFrame) -> pd.DataFrame:
    t = f["t_ms"].to_numpy().copy()
    t[500], t[501] = t[501], t[500]
    return f.assign(t_ms=t)


def repeated(f: pd.DataFrame) -> pd.DataFrame:
    t = f["t_ms"].to_numpy().copy()
    t[700] = t[699]
    return f.assign(t_ms=t)


MAT_MAP = MAP.replace('format = "csv"', 'format = "mat"').replace('"t_ms"', '"rec.t_ms"')
for _col in ("angle_deg", "cell_V", "fref_N", "i_mA"):
    MAT_MAP = MAT_MAP.replace(f'"{_col}"', f'"rec.{_col}"')


def as_struct(f: pd.DataFrame) -> dict[str, object]:
    return {"rec": {c: f[c].to_numpy() for c in f.columns}}


def as_matrix(f: pd.DataFrame) -> dict[str, object]:
    return {
        "rec": {
            "t_ms": f["t_ms"].to_numpy(),
            "angle_deg": f[["angle_deg", "fref_N"]].to_numpy(),
            "cell_V": f["cell_V"].to_numpy(),
            "fref_N": f["fref_N"].to_numpy(),
            "i_mA": f["i_mA"].to_numpy(),
        }
    }


def shorter_force(f: pd.DataFrame) -> dict[str, object]:
    v = as_struct(f)
    v["rec"]["cell_V"] = f["cell_V"].to_numpy()[:-5]  # type: ignore[index]
    return v


def existing_output(d: Path) -> list[str]:
    argv = csv_case()(d)
    (d / "out.h5").write_bytes(b"keep me")
    return argv


CASES = [
    Case(
        "missing-column",
        csv_case(change_map=lambda m: m.replace('"i_mA"', '"motor_I"')),
        ("rec.csv", "no column 'motor_I'", "signals.motor_current"),
    ),
    Case(
        "unknown-unit",
        csv_case(change_map=lambda m: m.replace('unit = "mA"', 'unit = "furlong"')),
        ("map.toml", "signals.motor_current.unit", "unknown unit 'furlong'"),
    ),
    Case(
        "volts-without-gain",
        csv_case(change_map=lambda m: m.replace("gain = 100.0\n", "")),
        ("map.toml", "signals.force.unit", "needs a calibration gain"),
    ),
    Case(
        "unknown-time-unit",
        csv_case(change_map=lambda m: m.replace('unit = "ms"', 'unit = "ticks"')),
        ("map.toml", "time.unit", "unknown unit 'ticks'"),
    ),
    Case("time-backwards", csv_case(backwards), ("rec.csv", "'t_ms'", "time goes backwards", "data row 502")),
    Case(
        "rate-does-not-match",
        csv_case(change_map=lambda m: m.replace("rate_hz = 1000.0", "rate_hz = 250.0")),
        ("rec.csv", "'t_ms'", "step by 1 ms (median)", "time.rate_hz = 250 Hz"),
    ),
    Case("time-repeats", csv_case(repeated), ("rec.csv", "'t_ms'", "time repeats")),
    Case(
        "gap-longer-than-a-tick",
        csv_case(lambda f: f.drop(index=range(3000, 3004))),
        ("rec.csv", "'t_ms'", "a gap of 5.000 ms", "max_step_ticks"),
    ),
    Case(
        "nan-run",
        csv_case(lambda f: _set(f, slice(4000, 4010), "cell_V", np.nan)),
        ("rec.csv", "'cell_V'", "run of 10 NaN samples", "max_nan_run"),
    ),
    Case(
        "nan-run-longer-than-allowed",
        csv_case(
            lambda f: _set(f, slice(4000, 4010), "cell_V", np.nan),
            change_map=lambda m: m.replace("rate_hz = 1000.0", "rate_hz = 1000.0\nmax_nan_run = 5"),
        ),
        ("rec.csv", "'cell_V'", "run of 10 NaN samples", "allows 5"),
    ),
    Case("nan-time", csv_case(lambda f: _set(f, [100], "t_ms", np.nan)), ("rec.csv", "'t_ms'", "no time stamp")),
    Case(
        "too-short-for-a-cycle", csv_case(lambda f: f.iloc[:4000]), ("rec.csv", "'angle_deg'", "too short for a cycle")
    ),
    Case(
        "not-a-number",
        csv_case(lambda f: _set(f, [50], "fref_N", "12,5 N")),
        ("rec.csv", "'fref_N'", "not a number", "data row 51"),
    ),
    Case(
        "units-row-disagrees",
        csv_case(
            text=lambda t: t.replace("\n", "\nms,deg,V,N,A\n", 1),
            change_map=lambda m: m.replace('format = "csv"', 'format = "csv"\nunits_row = true'),
        ),
        ("rec.csv", "'i_mA'", "units row says 'A'", "map says 'mA'"),
    ),
    Case(
        "map-unknown-key",
        csv_case(change_map=lambda m: m.replace("rate_hz = 1000.0", "rate = 1000.0")),
        ("map.toml", "time.rate is not a known key"),
    ),
    Case(
        "map-unknown-dataset",
        csv_case(change_map=lambda m: m + '\n[signals.torque]\ncolumn = "x"\nunit = "N"\n'),
        ("map.toml", "signals.torque is not a /signals dataset"),
    ),
    Case(
        "map-missing-needed",
        csv_case(change_map=lambda m: m.replace("[signals.motor_current]", "[signals.current_ref]")),
        ("map.toml", "[signals.motor_current] is missing"),
    ),
    Case(
        "map-subject-is-a-name",
        csv_case(change_map=lambda m: m.replace('"P01"', '"Jane Doe"')),
        ("map.toml", "attrs.subject must be a subject code"),
    ),
    Case("map-no-cycles", csv_case(change_map=lambda m: m.split("[cycles]")[0]), ("map.toml", "[cycles]")),
    Case(
        "map-thresholds-crossed",
        csv_case(change_map=lambda m: m.replace("low_rad = 0.1", "low_rad = 0.6")),
        ("map.toml", "cycles.low_rad"),
    ),
    Case("map-not-toml", csv_case(change_map=lambda m: m + "\n[time\n"), ("map.toml", "not valid TOML")),
    Case(
        "map-bad-range",
        csv_case(change_map=lambda m: m.replace("load_kg = 15.0", "load_kg = -3.0")),
        ("map.toml", "attrs.load_kg must be at least 0"),
    ),
    Case(
        "integer-column-with-fractions",
        csv_case(
            lambda f: f.assign(cyc=np.full(len(f), 0.5)),
            change_map=lambda m: m.split("[cycles]")[0] + '[signals.cycle]\ncolumn = "cyc"\nunit = "1"\n',
        ),
        ("rec.csv", "'cyc'", "whole numbers"),
    ),
    Case(
        "cycle-column-marks-none",
        csv_case(
            lambda f: f.assign(cyc=np.full(len(f), -1)),
            change_map=lambda m: m.split("[cycles]")[0] + '[signals.cycle]\ncolumn = "cyc"\nunit = "1"\n',
        ),
        ("rec.csv", "'cyc'", "too short for a cycle"),
    ),
    Case(
        "source-missing",
        lambda d: [*csv_case()(d)[:1], str(d / "none.csv"), *csv_case()(d)[2:]],
        ("none.csv", "no such source file"),
    ),
    Case("source-empty", csv_case(text=lambda t: ""), ("rec.csv", "empty")),
    Case("existing-output", existing_output, ("out.h5", "exists; use --force"), code=1),
    Case(
        "mat-not-a-mat-file",
        lambda d: (
            (d / "rec.mat").write_bytes(b"not a mat file at all" * 20),
            (d / "map.toml").write_text(MAT_MAP),
            ["import", str(d / "rec.mat"), "--map", str(d / "map.toml"), "--out", str(d / "out.h5")],
        )[2],
        ("rec.mat", "not a MAT file"),
    ),
    Case(
        "mat-missing-variable",
        mat_case(as_struct, MAT_MAP.replace('"rec.i_mA"', '"rec.current"')),
        ("rec.mat", "'rec.current'", "signals.motor_current"),
    ),
    Case(
        "mat-missing-top-variable",
        mat_case(as_struct, MAT_MAP.replace('"rec.t_ms"', '"log.t_ms"')),
        ("rec.mat", "no variable 'log.t_ms' (time)", "its variables are rec"),
    ),
    Case("mat-matrix-without-index", mat_case(as_matrix, MAT_MAP), ("rec.mat", "'rec.angle_deg'", "give index")),
    Case(
        "mat-unequal-lengths",
        mat_case(shorter_force, MAT_MAP),
        ("rec.mat", "'rec.cell_V'", "samples but the time column"),
    ),
    # --- exo export
    Case(
        "export-unknown-format",
        lambda d: ["export", str(d / "x.h5"), "-f", "xlsx", "--out", str(d / "x")],
        ("--format", "xlsx"),
    ),
    Case(
        "export-not-a-trial",
        lambda d: ((d / "x.h5").write_bytes(b"nope"), ["export", str(d / "x.h5"), "-f", "csv", "--out", str(d / "o")])[
            1
        ],
        ("x.h5", "not an HDF5 file"),
        code=1,
    ),
]


def snapshot(d: Path) -> dict[str, str]:
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() for p in d.rglob("*") if p.is_file()}


def test_the_table_covers_the_issue() -> None:
    ids = {c.id for c in CASES}
    assert len(ids) == len(CASES)
    for needed in (
        "missing-column",
        "unknown-unit",
        "time-backwards",
        "gap-longer-than-a-tick",
        "nan-run",
        "too-short-for-a-cycle",
    ):
        assert needed in ids


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, tmp_path: Path) -> None:
    argv = case.setup(tmp_path)
    before = snapshot(tmp_path)
    dirs_before = sorted(p.name for p in tmp_path.iterdir())
    res = CliRunner().invoke(app, argv)
    out = res.output
    assert res.exit_code == case.code, out
    assert "Traceback" not in out
    assert not isinstance(res.exception, (AttributeError, KeyError, TypeError, ValueError, IndexError)), res.exception
    errors = [line for line in out.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, out
    for word in case.expect:
        assert word in errors[0], (word, errors[0])
    assert len(errors[0]) < 400
    assert snapshot(tmp_path) == before  # nothing written, nothing changed
    assert sorted(p.name for p in tmp_path.iterdir()) == dirs_before  # no temporary file left


def test_a_good_recording_imports(tmp_path: Path) -> None:
    """The base of the table imports: the cases fail for their own reason only."""
    argv = csv_case()(tmp_path)
    res = CliRunner().invoke(app, argv)
    assert res.exit_code == 0, res.output
    assert "2 cycles" in res.output
