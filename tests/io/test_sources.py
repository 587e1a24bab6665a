"""Reading sources and units (exo_cli.io.sources, exo_cli.io.mapping): Simulink-style matrices
with an index (MAT v5 and v7.3), struct paths, the unit table."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from exo_cli.io import ImportInputError
from exo_cli.io.mapping import unit_factor
from exo_cli.io.mat73 import write_mat73
from exo_cli.io.sources import ColumnRef, column_key, read_csv_columns, read_mat_columns


def matrix() -> np.ndarray:
    """A Simulink "To File" matrix: row 1 time, rows 2-4 three signals, 500 samples."""
    t = np.arange(500) / 1000.0
    return np.vstack([t, np.sin(t), 2 * t, -t])


@pytest.mark.parametrize("version", ["5", "7.3"])
def test_matrix_rows_by_index(tmp_path: Path, version: str) -> None:
    path = tmp_path / "log.mat"
    data = {"ScopeData": matrix(), "run": {"gain": np.full(500, 3.0)}}
    if version == "5":
        scipy.io.savemat(path, data)
    else:
        write_mat73(path, data)
    refs = [
        ColumnRef("ScopeData", 1, "time"),
        ColumnRef("ScopeData", 3, "signals.force"),
        ColumnRef("run.gain", None, "signals.force_ref"),
    ]
    cols, fmt = read_mat_columns(path, refs)
    assert fmt == f"mat-v{version}"
    np.testing.assert_array_equal(cols[column_key(refs[0])], matrix()[0])
    np.testing.assert_array_equal(cols[column_key(refs[1])], matrix()[2])
    np.testing.assert_array_equal(cols[column_key(refs[2])], np.full(500, 3.0))
    with pytest.raises(ImportInputError, match="index 9 beyond its 4 signals"):
        read_mat_columns(path, [ColumnRef("ScopeData", 9, "time")])
    with pytest.raises(ImportInputError, match="is a 4x500 matrix; give index"):
        read_mat_columns(path, [ColumnRef("ScopeData", None, "time")])
    with pytest.raises(ImportInputError, match=r"no variable 'run\.nothing'"):
        read_mat_columns(path, [ColumnRef("run.nothing", None, "time")])


def test_csv_index_is_refused(tmp_path: Path) -> None:
    (tmp_path / "a.csv").write_text("t,x\n0,1\n1,2\n")
    with pytest.raises(ImportInputError, match="index is for MAT variables"):
        read_csv_columns(
            tmp_path / "a.csv", [ColumnRef("x", 2, "signals.force")], delimiter=",", comment="", units_row=False
        )


def test_csv_blank_cells_are_nan(tmp_path: Path) -> None:
    (tmp_path / "a.csv").write_text("t;x\n0;1.5\n1;\n2;nan\n3;4\n")
    cols, _ = read_csv_columns(
        tmp_path / "a.csv", [ColumnRef("x", None, "signals.force")], delimiter=";", comment="", units_row=False
    )
    got = cols["x#None"]
    assert got[0] == 1.5 and math.isnan(got[1]) and math.isnan(got[2]) and got[3] == 4.0


def test_unit_table() -> None:
    assert unit_factor("trunk_angle", "deg", None)[0] == pytest.approx(math.pi / 180)
    assert unit_factor("motor_velocity", "rpm", None)[0] == pytest.approx(2 * math.pi / 60)
    assert unit_factor("time", "ms", None)[0] == 1e-3
    assert unit_factor("force", "V", 100.0)[0] == 100.0
    assert unit_factor("force", "mV", 100.0)[0] == pytest.approx(0.1)
    assert unit_factor("force", "kgf", None)[0] == pytest.approx(9.80665)
    assert unit_factor("trunk_angle", "deg", -1.0)[0] == pytest.approx(-math.pi / 180)  # a sensor mounted reversed
    with pytest.raises(ValueError, match="unknown unit 'deg'"):
        unit_factor("force", "deg", None)  # a unit of another dimension
    with pytest.raises(ValueError, match="needs a calibration gain"):
        unit_factor("motor_position", "counts", None)
