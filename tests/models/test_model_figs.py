"""The model figures build, carry labels with units, and show the paper's points."""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib
import numpy as np
import pytest

from exo_cli.figures.registry import FigureContext, all_figures
from exo_cli.trial.reader import load_trial
from exo_cli.trial.schema import SIGNALS
from exo_cli.trial.writer import write_trial_file

matplotlib.use("Agg")

NAMES = ("fig2d", "fig10", "disc_forces", "fig6", "spine_relief")
UNIT = re.compile(r"\((N|s|deg|mm|cm|%)\)$")


@pytest.fixture(scope="module")
def trial_ctx(tmp_path_factory: pytest.TempPathFactory) -> FigureContext:
    path: Path = tmp_path_factory.mktemp("trial") / "t.h5"
    t = np.arange(0.0, 18.0, 0.02)
    cyc = np.where((t >= 1) & (t < 17), np.floor((t - 1) / 8), -1).astype(np.int32)
    ph = np.mod(t - 1, 8) / 8
    theta = np.where(cyc >= 0, np.radians(100) * 0.5 * (1 - np.cos(2 * np.pi * ph)), 0.0)
    sig = {c.name: np.zeros(t.size, dtype=c.dtype) for c in SIGNALS}
    sig.update(time=t, trunk_angle=theta, force=200 * np.sin(theta), cycle=cyc)
    attrs = {
        "software_version": "test",
        "created_utc": "2024-01-01T00:00:00Z",
        "plant": "sim",
        "subject": "S1",
        "load_kg": 15.0,
        "control_mode": "closed-loop",
        "rate_hz": 50.0,
        "protocol_toml": "",
        "config_json": "{}",
        "seed": 1,
    }
    write_trial_file(path, attrs, sig)
    return FigureContext(trials=[load_trial(path)])


def test_registered_with_the_right_needs() -> None:
    figs = all_figures()
    assert set(NAMES) <= set(figs)
    assert [figs[n].needs_trials for n in NAMES] == [False, False, False, False, True]


@pytest.mark.parametrize("name", NAMES)
def test_figure_builds_with_labelled_axes(name: str, trial_ctx: FigureContext) -> None:
    fig = all_figures()[name].func(trial_ctx)
    width = fig.get_size_inches()[0]
    assert width == pytest.approx(3.5) or width == pytest.approx(7.16)
    axes = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    assert axes
    for ax in axes:
        assert ax.get_xlabel() and ax.get_ylabel()
        assert UNIT.search(ax.get_ylabel()), ax.get_ylabel()
    fig.canvas.draw()  # renders without error


def test_fig10_shows_the_paper_points() -> None:
    fig = all_figures()["fig10"].func(FigureContext())
    ax = fig.axes[0]
    marker_lines = [ln for ln in ax.get_lines() if ln.get_linestyle() == "None"]
    x, y = (np.asarray(v, dtype=float) for v in marker_lines[0].get_data())
    assert np.allclose(x, [0, 70, 100]) and np.allclose(y, [0, 2.62, 5.23])


def test_fig6_has_the_niosh_line() -> None:
    fig = all_figures()["fig6"].func(FigureContext())
    ys = [float(np.asarray(ln.get_ydata())[0]) for ln in fig.axes[0].get_lines()]
    assert 3400.0 in ys and 3751.0 in ys  # NIOSH action limit, paper's unassisted peak
