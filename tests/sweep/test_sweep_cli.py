"""``exo sweep``, ``exo analyze SWEEP.parquet`` and ``exo plot-figures SWEEP.parquet`` through
the command line: the table and its metadata, the summary's numbers (checked against an
independent computation), the figures, and a light ``exo --help``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest
from conftest import rows_of
from typer.testing import CliRunner

from exo_cli import __version__
from exo_cli.cli.main import app
from exo_cli.figures.registry import FigureContext, all_figures
from exo_cli.sweep.results import META_KEY, read_sweep
from exo_cli.sweep.summary import summarize

runner = CliRunner()
SWEEP_FIGS = ("sweep_rmse", "sweep_hysteresis", "sweep_sensitivity")


@pytest.fixture(scope="module")
def table(tiny_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small sweep through the command line, on the default local process pool."""
    out = tmp_path_factory.mktemp("cli") / "small.parquet"
    res = runner.invoke(app, ["sweep", str(tiny_dir / "small.toml"), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert f"wrote {out}: 24 runs (24 complete, 0 aborted)" in res.stdout
    assert "local processes" in res.stdout and "batches" in res.stderr  # the pool, the progress bar
    return out


def test_table_has_a_row_per_run_and_the_spec_in_its_metadata(
    table: Path, tiny_dir: Path, small_reference: Path
) -> None:
    t = pq.read_table(table)
    assert t.column_names == [
        "run",
        "point",
        "subject",
        "seed",
        "plant.cable.mu",
        "gain",
        "tracking.rmse_n",
        "tracking.max_abs_error_n",
        "hysteresis.loop_area_an_mean",
        "hysteresis.max_branch_gap_a",
        "hysteresis.higher_branch",
        "complete_cycles",
        "status",
        "abort_reason",
    ]
    assert t.num_rows == 24 and t.column("run").to_pylist() == list(range(24))
    meta = t.schema.metadata
    assert meta[b"spec_toml"].decode() == (tiny_dir / "small.toml").read_text()
    assert meta[b"software_version"].decode() == __version__
    doc = json.loads(meta[META_KEY])
    assert doc["schema"] == "exo-sweep/1" and doc["runs"] == 24
    assert doc["protocol_toml"] == (tiny_dir / "tiny.toml").read_text()
    assert [p["column"] for p in doc["parameters"]] == ["plant.cable.mu", "gain"]
    assert rows_of(table).equals(rows_of(small_reference))  # pool and in-process agree


def test_analyze_ranks_parameters_by_the_stated_measure(table: Path) -> None:
    res = runner.invoke(app, ["analyze", str(table)])
    assert res.exit_code == 0, res.output
    assert "Which parameters move the RMS tracking error" in res.stdout
    assert "plant.cable.mu" in res.stdout and "gain" in res.stdout and "Spearman" in res.stdout
    res = runner.invoke(app, ["analyze", str(table), "--json"])
    assert res.exit_code == 0
    doc = json.loads(res.stdout)
    assert doc["schema"] == "exo-sweep-summary/1" and doc["runs"] == 24 and doc["complete"] == 24
    ranked = doc["metrics"]["tracking.rmse_n"]["sensitivity"]
    effects = [r["effect"] for r in ranked]
    assert effects == sorted(effects, reverse=True)
    assert {r["parameter"] for r in ranked} == {"plant.cable.mu", "gain", "subject"}
    frame = pq.read_table(table).to_pandas()
    for r in ranked:  # against pandas and scipy directly
        means = frame.groupby(r["parameter"])["tracking.rmse_n"].mean()
        assert r["effect"] == pytest.approx(means.max() - means.min(), rel=1e-12)
        if r["parameter"] != "subject":
            from scipy.stats import spearmanr

            rho = spearmanr(frame[r["parameter"]], frame["tracking.rmse_n"]).statistic
            assert r["spearman_rho"] == pytest.approx(rho, rel=1e-12)
    res = runner.invoke(app, ["analyze", str(table), "--csv", "x.csv"])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1


def test_aborted_runs_are_counted_apart(tiny_dir: Path, tmp_path: Path) -> None:
    (tmp_path / "tiny.toml").write_bytes((tiny_dir / "tiny.toml").read_bytes())
    spec = tmp_path / "d.toml"  # 20 N s/rad at the 4 rad/s of a 1 s bend: over the 300 N limit
    spec.write_text(
        'protocol = "tiny.toml"\nsubjects = ["S1"]\nreplicates = 3\n[[parameters]]\n'
        'path = "controller.impedance.damping_n_s_per_rad"\nvalues = [5.0, 20.0]\n'
    )
    out = tmp_path / "d.parquet"
    assert runner.invoke(app, ["sweep", str(spec), "--out", str(out), "--workers", "1", "-q"]).exit_code == 0
    frame = pq.read_table(out).to_pandas()
    aborted = frame[frame["status"] == "aborted"]
    assert len(aborted) > 0 and (aborted["abort_reason"].str.contains("hard limit")).all()
    assert frame.loc[frame["status"] == "complete", "tracking.rmse_n"].notna().all()
    doc = summarize(read_sweep(out))
    assert doc["aborted"] == len(aborted) and sum(doc["abort_reasons"].values()) == len(aborted)
    (r,) = doc["metrics"]["tracking.rmse_n"]["sensitivity"]
    assert sum(level["n"] for level in r["level_means"]) == len(frame) - len(aborted)


def test_plot_figures_draws_the_sweep_figures_only(table: Path, tmp_path: Path) -> None:
    res = runner.invoke(app, ["plot-figures", str(table), "--out", str(tmp_path), "--format", "png"])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f"{n}.png" for n in SWEEP_FIGS)
    res = runner.invoke(app, ["plot-figures", "--out", str(tmp_path / "m"), "--format", "png", "--only", "sweep_rmse"])
    assert res.exit_code == 0 and "skipped sweep_rmse" in res.stderr  # no table: nothing to draw


@pytest.mark.parametrize("name", SWEEP_FIGS)
def test_sweep_figures_layout_and_numbers(table: Path, name: str) -> None:
    """Every text inside the canvas, annotation boxes apart, labelled axes with units, and the
    effects printed on the figure are the summary's."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.offsetbox import AnchoredText
    from matplotlib.text import Text

    from exo_cli.figures.style import publication_style

    sweep = read_sweep(table)
    doc = summarize(sweep)
    with publication_style():
        fig = all_figures()[name].func(FigureContext(extra={"sweep": sweep}))
        agg = FigureCanvasAgg(fig)
        agg.draw()  # type: ignore[no-untyped-call]
        renderer = agg.get_renderer()  # type: ignore[no-untyped-call]
        canvas = fig.bbox
        for ax in fig.axes:
            if not ax.get_visible():
                continue
            bb = ax.get_tightbbox(renderer)
            assert bb is not None
            assert bb.x0 >= canvas.x0 - 1 and bb.x1 <= canvas.x1 + 1 and bb.y0 >= canvas.y0 - 1
            assert bb.y1 <= canvas.y1 + 1
            boxes = [c.get_window_extent(renderer) for c in ax.get_children() if isinstance(c, AnchoredText)]
            for b in boxes:
                assert b.x1 <= ax.bbox.x1 + 1 and b.y1 <= ax.bbox.y1 + 1
            assert len(boxes) <= 1 or not boxes[0].overlaps(boxes[1])
            for label in (ax.get_xlabel(), ax.get_ylabel()):
                if label:
                    assert "(" in label and label.endswith(")"), label
        suptitle = fig.get_suptitle() and fig._suptitle  # type: ignore[attr-defined]
        free = [suptitle, *fig.texts, *(t for ax in fig.axes for t in ax.texts)]
        for t in free:  # the texts placed by hand (tick labels are in the tight boxes above)
            if t and t.get_visible() and t.get_text():
                e = t.get_window_extent(renderer)
                assert e.x0 >= canvas.x0 - 1 and e.x1 <= canvas.x1 + 1, t.get_text()
                assert e.y0 >= canvas.y0 - 1 and e.y1 <= canvas.y1 + 1, t.get_text()
    shown = " ".join(t.get_text() for t in fig.findobj(Text))
    if name == "sweep_rmse":
        for r in doc["metrics"]["tracking.rmse_n"]["sensitivity"]:
            assert f"effect {r['effect']:.3g} N" in shown
    if name == "sweep_hysteresis":
        for r in doc["metrics"]["hysteresis.max_branch_gap_a"]["sensitivity"]:
            assert f"effect {r['effect']:.3g} A" in shown


def test_dry_run_writes_nothing(tiny_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "x.parquet"
    res = runner.invoke(app, ["sweep", str(tiny_dir / "small.toml"), "--out", str(out), "--dry-run"])
    assert res.exit_code == 0
    assert "6 points x 2 subject(s) x 2 seed(s) = 24 runs" in res.stdout and "6 batches" in res.stdout
    assert not out.exists() and not Path(str(out) + ".parts").exists()


def test_conflicting_options_exit_2(tiny_dir: Path, tmp_path: Path) -> None:
    res = runner.invoke(
        app,
        [
            "sweep",
            str(tiny_dir / "small.toml"),
            "--out",
            str(tmp_path / "x.parquet"),
            "--workers",
            "2",
            "--scheduler",
            "tcp://127.0.0.1:9",
        ],
    )
    assert res.exit_code == 2 and res.stderr.count("\n") == 1
    res = runner.invoke(app, ["sweep", str(tiny_dir / "small.toml"), "--out", str(tmp_path / "x.csv")])
    assert res.exit_code == 2


def test_help_does_not_import_the_sweep_machinery() -> None:
    code = (
        "import sys; from typer.testing import CliRunner; from exo_cli.cli.main import app; "
        "r = CliRunner().invoke(app, ['--help']); assert 'sweep' in r.stdout, r.stdout; "
        "r = CliRunner().invoke(app, ['sweep', '--help']); assert r.exit_code == 0; "
        "print(sorted(m for m in ('pyarrow', 'dask', 'distributed', 'pandas', 'exo_cli.sweep.plan') "
        "if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_sweep_summary_reads_only_sweep_tables(tmp_path: Path) -> None:
    plain = tmp_path / "plain.parquet"
    pd.DataFrame({"a": [1, 2]}).to_parquet(plain)
    res = runner.invoke(app, ["analyze", str(plain)])
    assert res.exit_code == 1 and "not an exo sweep table" in res.stderr
    res = runner.invoke(app, ["analyze", str(tmp_path / "missing.parquet")])
    assert res.exit_code == 2
