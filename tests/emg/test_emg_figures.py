"""The EMG figures draw from a simulated trial with EMG and say what they show."""

from __future__ import annotations

from pathlib import Path

import pytest

from exo_cli.figures.output import plot_figures


def test_emg_figures_are_drawn(files: dict[str, Path], tmp_path: Path) -> None:
    written, problems = plot_figures(
        [files["stoop"]], tmp_path, formats=("png",), only=["emg_ensemble", "emg_cycle"], echo=lambda *_: None
    )
    assert not problems and {p.name for p in written} == {"emg_ensemble.png", "emg_cycle.png"}
    assert all(p.stat().st_size > 20_000 for p in written)


def test_emg_figure_without_emg_is_skipped(files: dict[str, Path], tmp_path: Path) -> None:
    import h5py

    bare = tmp_path / "bare.h5"
    bare.write_bytes(files["stoop"].read_bytes())
    with h5py.File(bare, "r+") as f:
        del f["streams"]
    said: list[str] = []
    written, _ = plot_figures(
        [bare], tmp_path / "out", formats=("png",), only=["emg_ensemble"], echo=lambda *_: None, echo_err=said.append
    )
    assert written == [] and any("no trial with an EMG stream" in s for s in said)
    pytest.importorskip("matplotlib")
