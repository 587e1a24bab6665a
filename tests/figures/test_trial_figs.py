"""Trial figures and ``exo plot-figures``: files written, never overwritten, numbers on the
figures equal to ``exo analyze``'s, no text outside the canvas, no legend over an annotation."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from exo_cli.analysis.report import analyze_files, load_trials
from exo_cli.analysis.synthetic import SyntheticSpec, write_synthetic_trial
from exo_cli.cli.main import app
from exo_cli.figures.registry import FigureContext, all_figures

runner = CliRunner()
TRIAL_FIGS = ("fig11", "fig12", "fig13", "tracking_comparison")


@pytest.fixture(scope="module")
def trial_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("trials")
    write_synthetic_trial(out / "closed_S1.h5", SyntheticSpec(cycles=3, seed=1, subject="S1"))
    write_synthetic_trial(out / "closed_S2.h5", SyntheticSpec(cycles=3, seed=2, subject="S2"))
    write_synthetic_trial(
        out / "open_S1.h5", SyntheticSpec(cycles=3, seed=3, subject="S1", control_mode="open-loop", lag_s=0.1)
    )
    return out


@pytest.fixture(scope="module")
def ctx(trial_dir: Path) -> FigureContext:
    trials, problems = load_trials(sorted(trial_dir.glob("*.h5")))
    assert not problems
    return FigureContext(trials=trials)


def texts(fig) -> list[str]:  # type: ignore[no-untyped-def]
    from matplotlib.text import Text

    return [t.get_text() for t in fig.findobj(Text) if t.get_visible() and t.get_text()]


def test_plot_figures_writes_each_figure_in_each_format(trial_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "figs"
    res = runner.invoke(
        app, ["plot-figures", str(trial_dir), "--out", str(out), "--format", "png,svg", "--only", ",".join(TRIAL_FIGS)]
    )
    assert res.exit_code == 0, res.output
    for name in TRIAL_FIGS:
        for ext in ("png", "svg"):
            path = out / f"{name}.{ext}"
            assert path.stat().st_size > 5000, path
            assert f"wrote {path}" in res.stdout
    assert (out / "fig12.svg").read_text().lstrip().startswith("<?xml")
    assert (out / "fig12.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_existing_figures_are_not_overwritten(trial_dir: Path, tmp_path: Path) -> None:
    args = ["plot-figures", str(trial_dir), "--out", str(tmp_path), "--format", "png", "--only", "fig13"]
    assert runner.invoke(app, args).exit_code == 0
    target = tmp_path / "fig13.png"
    before = target.read_bytes()
    res = runner.invoke(app, args)
    assert res.exit_code == 1 and "--force" in res.stderr
    assert target.read_bytes() == before
    assert runner.invoke(app, [*args, "--force"]).exit_code == 0


def test_usage_errors_are_one_sentence(trial_dir: Path, tmp_path: Path) -> None:
    res = runner.invoke(app, ["plot-figures", "--out", str(tmp_path), "--only", "fig99"])
    assert res.exit_code == 2
    assert "fig99" in res.stderr and all(n in res.stderr for n in TRIAL_FIGS)
    assert res.stderr.count("\n") == 1
    res = runner.invoke(app, ["plot-figures", "--out", str(tmp_path), "--only", "fig12"])
    assert res.exit_code == 2 and "needs trial files" in res.stderr
    res = runner.invoke(app, ["plot-figures", str(trial_dir), "--out", str(tmp_path), "--format", "jpg"])
    assert res.exit_code == 2 and "png" in res.stderr


def test_comparison_needs_both_modes(trial_dir: Path, tmp_path: Path) -> None:
    res = runner.invoke(
        app,
        [
            "plot-figures",
            str(trial_dir / "closed_S1.h5"),
            "--out",
            str(tmp_path),
            "--format",
            "png",
            "--only",
            "tracking_comparison,fig12",
        ],
    )
    assert res.exit_code == 0
    assert "skipped tracking_comparison" in res.stderr
    assert (tmp_path / "fig12.png").exists()
    assert not (tmp_path / "tracking_comparison.png").exists()


def test_numbers_on_figures_are_the_analysis_numbers(ctx: FigureContext, trial_dir: Path) -> None:
    doc = analyze_files([trial_dir])
    closed = doc["by_mode"]["closed-loop"]
    specs = all_figures()
    fig13 = " ".join(texts(specs["fig13"].func(ctx)))
    assert f"RMSE {closed['tracking']['rmse_n']:.2f} N" in fig13
    assert f"{closed['tracking']['rmse_pct_peak']:.1f} %" in fig13
    fig12 = " ".join(texts(specs["fig12"].func(ctx)))
    fit = closed["linearity"]["force"]
    assert f"fit {fit['slope_n']:.1f} sin θ" in fig12 and f"R² = {fit['r2']:.3f}" in fig12
    fig11 = " ".join(texts(specs["fig11"].func(ctx)))
    for mode in ("closed-loop", "open-loop"):
        assert f"loop area {doc['by_mode'][mode]['hysteresis']['loop_area_an_mean']:.1f}" in fig11
    comparison = " ".join(texts(specs["tracking_comparison"].func(ctx)))
    assert f"RMSE {doc['by_mode']['open-loop']['tracking']['rmse_n']:.2f} N" in comparison


@pytest.mark.parametrize("name", TRIAL_FIGS)
def test_layout_no_clipped_text_no_overlaps(ctx: FigureContext, name: str) -> None:
    """Every text inside the canvas; legends and annotation boxes do not overlap; every axis
    that shows data has a label with a unit in parentheses."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.offsetbox import AnchoredText

    from exo_cli.figures.style import publication_style

    with publication_style():
        fig = all_figures()[name].func(ctx)
        agg = FigureCanvasAgg(fig)
        agg.draw()  # type: ignore[no-untyped-call]
        renderer = agg.get_renderer()  # type: ignore[no-untyped-call]
        canvas = fig.bbox
        for ax in fig.axes:
            # everything drawn for the axes: tick labels, axis labels, title, legend, boxes
            bb = ax.get_tightbbox(renderer)
            assert bb is not None
            assert bb.x0 >= canvas.x0 - 1 and bb.x1 <= canvas.x1 + 1, (name, ax.get_title())
            assert bb.y0 >= canvas.y0 - 1 and bb.y1 <= canvas.y1 + 1, (name, ax.get_title())
            boxes = [c.get_window_extent(renderer) for c in ax.get_children() if isinstance(c, AnchoredText)]
            legend = ax.get_legend()
            if legend is not None:
                boxes.append(legend.get_window_extent(renderer))
            for i, a in enumerate(boxes):
                for b in boxes[i + 1 :]:
                    assert not a.overlaps(b), f"{name}: legend/annotation overlap"
            if ax.get_xlabel():
                assert "(" in ax.get_xlabel() and ")" in ax.get_xlabel()
            if ax.get_ylabel():
                assert "(" in ax.get_ylabel() and ")" in ax.get_ylabel()
        assert any(ax.get_ylabel() for ax in fig.axes) and any(ax.get_xlabel() for ax in fig.axes)


def test_width_option_sets_ieee_widths(ctx: FigureContext) -> None:
    from exo_cli.figures.style import DOUBLE_COLUMN_IN, SINGLE_COLUMN_IN

    fig = all_figures()["fig12"].func(ctx)
    assert fig.get_size_inches()[0] == pytest.approx(SINGLE_COLUMN_IN)
    wide = FigureContext(trials=ctx.trials, analysis=ctx.analysis, extra={"width": "double"})
    assert all_figures()["fig12"].func(wide).get_size_inches()[0] == pytest.approx(DOUBLE_COLUMN_IN)
    assert all_figures()["fig11"].func(ctx).get_size_inches()[0] == pytest.approx(
        DOUBLE_COLUMN_IN  # two control modes side by side
    )


def test_model_figures_draw_without_trial_files(tmp_path: Path) -> None:
    model = [n for n, s in all_figures().items() if not s.needs_trials]
    if not model:
        pytest.skip("no model figure registered yet")
    res = runner.invoke(app, ["plot-figures", "--out", str(tmp_path), "--format", "svg", "--only", model[0]])
    assert res.exit_code == 0, res.output
    assert (tmp_path / f"{model[0]}.svg").exists()
