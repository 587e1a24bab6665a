"""The shared publication style: IEEE widths, 8 pt text, vector-friendly fonts, restored after."""

from __future__ import annotations

import matplotlib as mpl
import pytest

from exo_cli.figures import style


def test_new_figure_widths_and_aspect() -> None:
    with style.publication_style():
        fig, _ax = style.new_figure("single", aspect=0.5)
        assert tuple(fig.get_size_inches()) == pytest.approx((3.5, 1.75))
        fig, axes = style.new_figure("double", nrows=2, ncols=3, squeeze=False)
        assert fig.get_size_inches()[0] == pytest.approx(7.16) and axes.shape == (2, 3)
        fig, _ = style.new_figure(5.0)
        assert fig.get_size_inches()[0] == pytest.approx(5.0)
    with pytest.raises(ValueError, match="single"):
        style.width_in("triple")  # type: ignore[arg-type]


def test_style_is_scoped_and_print_ready() -> None:
    before = mpl.rcParams["font.size"]
    with style.publication_style():
        assert mpl.rcParams["font.size"] == 8.0
        assert mpl.rcParams["pdf.fonttype"] == 42  # TrueType embedded, editable text
        assert mpl.rcParams["svg.fonttype"] == "none"  # text stays text in SVG
        assert mpl.rcParams["savefig.dpi"] == 300
        _fig, ax = style.new_figure()
        label = ax.set_xlabel("x")
        assert label.get_fontsize() == 8.0
    assert mpl.rcParams["font.size"] == before


def test_axis_label_carries_the_unit() -> None:
    assert style.axis_label("cable force", "N") == "Cable force (N)"
    assert style.axis_label("ratio", None) == "Ratio"
