"""The Bode figure of the designed loop: registered, drawn without trial files, the numbers on it
the loop model's, the curves the model's exact frequency response."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from exo_cli.cli.main import app
from exo_cli.control.loop_model import loop_from_design_inputs, open_loop_response
from exo_cli.control.tuning import PidDesignInputs, design_pid
from exo_cli.figures.loop_figs import BODE_FIGURE, loop_bode
from exo_cli.figures.registry import FigureContext, all_figures


def test_registered_and_drawn_by_plot_figures(tmp_path: Path) -> None:
    assert BODE_FIGURE in all_figures() and not all_figures()[BODE_FIGURE].needs_trials
    res = CliRunner().invoke(app, ["plot-figures", "--only", BODE_FIGURE, "--out", str(tmp_path), "--format", "png"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / f"{BODE_FIGURE}.png").stat().st_size > 10_000


def test_marks_and_labels_come_from_the_loop() -> None:
    d = PidDesignInputs()
    r = design_pid(d)
    m = loop_from_design_inputs(d, r.kp_rad_s_per_n, r.ki_rad_s2_per_n)
    fig = loop_bode(FigureContext(extra={"loops": [("designed", m)]}))
    ax_m, ax_p = fig.axes[:2]
    assert ax_m.get_ylabel() == "Magnitude (dB)" and ax_p.get_ylabel() == "Phase (deg)"
    assert ax_p.get_xlabel() == "Frequency (Hz)"
    from matplotlib.text import Text

    text = " ".join(t.get_text() for t in fig.findobj(Text))
    assert f"f_c {m.crossover_hz:.2f} Hz" in text and f"GM {m.gain_margin_db:.1f} dB" in text
    # the open-loop magnitude curve is the model's exact response
    line = ax_m.get_lines()[0]
    f, db = line.get_xdata(), line.get_ydata()
    expected = 20 * np.log10(np.abs(open_loop_response(m, 2 * math.pi * np.asarray(f))))
    assert np.allclose(db, expected)
    # the crossover dot sits on 0 dB at the crossover frequency
    dots = [ln for ln in ax_m.get_lines() if ln.get_marker() == "o"]
    assert dots and np.allclose(dots[0].get_xdata(), [m.crossover_hz]) and np.allclose(dots[0].get_ydata(), [0.0])
