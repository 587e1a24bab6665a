"""``exo reproduce``: the whole paper from nothing into one folder.

Simulates the paper's session (3 subjects x 10 stoop cycles) closed loop and open loop, analyses
both with ``exo analyze``'s functions, draws every registered figure, and writes ``report.md``
and ``report.json``: each computed result beside the paper's published value (``data/``), with
the difference and the source. Nothing is typed in: every number is computed here.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from exo_cli import __version__
from exo_cli.errors import OutputExistsError
from exo_cli.resources import resource_path

PROTOCOL = "stoop-8s.toml"
#: The open-loop comparison overshoots the 300 N hard limit at the bottom of the stoop (capstan
#: friction and gear back-driving while the wearer pulls cable out). On the simulated plant it
#: runs with this limit so that it completes; on a person it must not be run at this gain.
OPEN_LOOP_MAX_FORCE_N = 450.0


@dataclass
class ReproduceResult:
    out: Path
    report_md: Path
    report_json: Path
    figures: list[Path]
    trials: dict[str, list[Path]]
    wall_s: float


def _paper() -> dict[str, dict[str, Any]]:
    import tomllib

    with resource_path("data", "paper_values.toml").open("rb") as fh:
        return {k: dict(v) for k, v in tomllib.load(fh).items()}


def with_difference(row: dict[str, Any]) -> dict[str, Any]:
    """The row with ``difference`` (computed - paper) and ``difference_pct`` where both exist."""
    c, p = row.get("computed"), row.get("paper")
    ok = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (c, p))
    diff = float(c) - float(p) if ok else None  # type: ignore[arg-type]
    return {**row, "difference": diff, "difference_pct": 100.0 * diff / float(p) if diff is not None and p else None}  # type: ignore[arg-type]


def _row(
    name: str,
    computed: float | str | None,
    unit: str,
    paper_key: str | None,
    note: str,
    paper: dict[str, dict[str, Any]],
    source: str | None = None,
) -> dict[str, Any]:
    pv = paper.get(paper_key or "", {})
    return with_difference(
        {
            "name": name,
            "computed": computed,
            "unit": unit,
            "paper": pv.get("value"),
            "paper_source": pv.get("source", source or "not in the paper"),
            "note": note,
        }
    )


def _mean_trunk_peak(paths: list[Path]) -> tuple[float, float]:
    """Peak of the mean trunk angle over every complete cycle (deg) and where it falls (%)."""
    from exo_cli.analysis import load_dataframe, resample_cycle, split_cycles

    rows = []
    for p in paths:
        df = load_dataframe(p, truth=False)
        for g in split_cycles(df).values():
            rows.append(resample_cycle(g["trunk_angle"].to_numpy(), g["time"].to_numpy()))
    mean = np.mean(np.vstack(rows), axis=0)
    k = int(np.argmax(mean))
    return math.degrees(float(mean[k])), 100.0 * k / (mean.size - 1)


def trial_rows(closed: dict[str, Any], open_: dict[str, Any], closed_paths: list[Path]) -> list[dict[str, Any]]:
    """The experiment's results (Sec. VI) beside the paper's."""
    from exo_cli.plant.sim.calibration import pull_at_nominal_torque_n, speed_at_nominal_speed_m_s

    paper = _paper()
    tc, to = closed["pooled"]["tracking"], open_["pooled"]["tracking"]
    lc = closed["pooled"]["linearity"]
    hc, ho = closed["pooled"]["hysteresis"], open_["pooled"]["hysteresis"]
    n_cycles = sum(f["complete_cycles"] for f in closed["files"])
    peak_deg, peak_pct = _mean_trunk_peak(closed_paths)
    return [
        _row(
            "RMS force-tracking error, closed loop, pooled",
            tc["rmse_n"],
            "N",
            "rmse_n",
            f"Pooled over {len(closed['files'])} simulated subjects, {n_cycles} cycles in all. "
            "The simulated error comes from the unsmooth part of the wearer's bend, the stiffening "
            "brace-tissue interface (the loop is slowest at low force), sheath friction reversals, "
            "the load-cell filter and the CAN delays, against a PI loop whose gains come from a stated "
            "design rule (`exo tune`), not from this number (benchmarks/plant_sweep.py gives the budget). "
            "The paper's gains are not published.",
            paper,
        ),
        _row(
            "RMS error in % of the 200 N peak",
            100.0 * tc["rmse_n"] / 200.0,
            "%",
            "rmse_pct_of_200n",
            "The paper divides by the nominal 200 N peak.",
            paper,
        ),
        _row(
            "RMS error in % of the largest reference (metrics.md rmse_pct_peak)",
            tc["rmse_pct_peak"],
            "%",
            None,
            f"metrics.md divides by max(force_ref) = {tc['peak_ref_n']:.1f} N: the damping term 20 dtheta/dt "
            "lifts the reference above 200 N during flexion.",
            paper,
            source="design/metrics.md",
        ),
        _row(
            "slope of force against sin(theta) (Fig. 12)",
            lc["force"]["slope_n"],
            "N",
            "spring_gain_n",
            f"Least squares over every in-cycle sample; R^2 = {lc['force']['r2']:.4f}, the desired spring's "
            f"own slope {lc['force_ref']['slope_n']:.1f} N (the damping term and the ramp move it off 200).",
            paper,
        ),
        _row(
            "R^2 of force against sin(theta) (Fig. 12)",
            lc["force"]["r2"],
            "1",
            "linearity_r2",
            "The paper shows the relation as 'highly linear' without a number.",
            paper,
        ),
        _row(
            "RMS error, open loop (current only), pooled",
            to["rmse_n"],
            "N",
            "open_loop",
            f"{to['rmse_n'] / tc['rmse_n']:.1f} x the closed-loop error. The open loop delivers up to "
            f"{to['peak_ref_n'] + to['max_abs_error_n']:.0f} N at the bottom of the stoop (the hard limit "
            f"is raised to {OPEN_LOOP_MAX_FORCE_N:.0f} N for this simulated comparison).",
            paper,
        ),
        _row(
            "current-force loop area, closed loop (Fig. 11)",
            hc["loop_area_an_mean"],
            "A N",
            "hysteresis",
            f"Mean over cycles (SD {hc['loop_area_an_sd']:.1f}); higher branch: {hc['higher_branch']}, "
            f"branch ratio {hc['branch_ratio']:.2f}, largest gap {hc['max_branch_gap_a']:.2f} A.",
            paper,
        ),
        _row(
            "current-force loop area, open loop (Fig. 11)",
            ho["loop_area_an_mean"],
            "A N",
            "hysteresis",
            f"Higher branch: {ho['higher_branch']}, branch ratio {ho['branch_ratio']:.2f}, largest gap "
            f"{ho['max_branch_gap_a']:.2f} A.",
            paper,
        ),
        _row(
            "cable pull at the nominal motor torque",
            pull_at_nominal_torque_n(),
            "N",
            "max_pull_n",
            "Simulated stall against the standing wearer; 2 Nm x 36 / 0.05 m = 1440 N ideal, the gear "
            "losses change sign at standstill.",
            paper,
        ),
        _row(
            "cable speed at the nominal motor speed",
            speed_at_nominal_speed_m_s(),
            "m/s",
            "max_cable_speed_m_s",
            "Simulated free pay-out at 1500 rpm.",
            paper,
        ),
        _row(
            "peak of the mean trunk angle",
            peak_deg,
            "deg",
            "peak_trunk_angle_deg",
            "The simulated subjects' motion parameters are set within design/plant.md's ranges.",
            paper,
        ),
        _row(
            "where the mean trunk angle peaks",
            peak_pct,
            "%",
            "peak_trunk_angle_time_pct",
            "The subjects' bottom fraction (0.42-0.44) sets it.",
            paper,
        ),
    ]


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v)


def render_markdown(doc: dict[str, Any]) -> str:
    lines = [
        "# exo reproduce: the paper's results from the simulated plant",
        "",
        f"exo-cli {doc['software_version']}, seed {doc['seed']}, {doc['wall_s']:.1f} s. "
        "Every computed value below comes from the files in `trials/` through `exo analyze`'s functions "
        "or from the models; the paper's values and their sources are in `data/`.",
        "",
    ]
    for title, key in (
        ("Experiment (Sec. VI, Fig. 11-13)", "trial_results"),
        ("Models (Sec. III-IV)", "model_results"),
    ):
        lines += [
            f"## {title}",
            "",
            "| result | computed | paper | difference | unit | source |",
            "| --- | --- | --- | --- | --- | --- |",
        ]
        for r in doc[key]:
            diff = "-" if r.get("difference") is None else f"{r['difference']:+.3g}"
            if r.get("difference_pct") is not None:
                diff += f" ({r['difference_pct']:+.0f} %)"
            lines.append(
                f"| {r['name']} | {_fmt(r['computed'])} | {_fmt(r['paper'])} | {diff} | {r['unit']} "
                f"| {r['paper_source']} |"
            )
        lines += ["", "Notes:", ""]
        for r in doc[key]:
            lines.append(f"- **{r['name']}**: {r['note']}")
        lines.append("")
    lines += ["## Files", ""]
    for mode, paths in doc["trials"].items():
        lines.append(f"- {mode}: " + ", ".join(f"`{Path(p).name}`" for p in paths))
    lines.append(f"- figures: {len(doc['figures'])} files in `figures/`")
    for stop in doc.get("stops", []):
        lines.append(f"- stopped: {stop}")
    return "\n".join(lines) + "\n"


def reproduce(
    out: Path,
    *,
    seed: int = 0,
    cycles: int | None = None,
    formats: tuple[str, ...] = ("png", "pdf", "svg"),
    force: bool = False,
    echo: Callable[[str], None] = print,
    progress: Callable[[str], None] | None = None,
) -> ReproduceResult:
    from exo_cli.analysis import analyze_files
    from exo_cli.figures.output import plot_figures
    from exo_cli.models.report import model_results
    from exo_cli.protocol import load_protocol
    from exo_cli.run.session import SessionOptions, run_session

    t0 = time.perf_counter()
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not force:
        raise OutputExistsError(f"{out}: the folder exists and is not empty; use --force to overwrite its files.")
    say = progress or (lambda _m: None)
    path = resource_path("protocols", PROTOCOL)
    protocols = {
        "closed-loop": load_protocol(path),
        "open-loop": load_protocol(path, overrides={"safety.max_force_n": OPEN_LOOP_MAX_FORCE_N}),
    }
    trials: dict[str, list[Path]] = {}
    stops: list[str] = []
    for mode, proto in protocols.items():
        say(f"simulating {mode}")
        res = run_session(
            proto,
            proto.subjects,
            SessionOptions(
                mode=mode,
                cycles=cycles,
                seed=seed,
                out=out / "trials" / mode,
                force=force,
                cli={"command": "reproduce", "seed": seed, "cycles": cycles},
            ),
        )
        trials[mode] = [o.path for o in res.outcomes]
        stops += [f"{o.path.name}: {o.reason}" for o in res.outcomes if o.status != "complete"]
    say("analysing")
    analyses = {mode: analyze_files(paths) for mode, paths in trials.items()}
    for mode, doc in analyses.items():
        (out / f"analysis-{mode}.json").write_text(json.dumps(doc, indent=1, default=str))
    say("drawing figures")
    figures, _ = plot_figures(
        [p for paths in trials.values() for p in paths],
        out / "figures",
        formats=formats,
        force=force,
        echo=lambda _m: None,
    )
    say("writing the report")
    wall = time.perf_counter() - t0
    doc = {
        "schema": "exo-reproduce/1",
        "software_version": __version__,
        "seed": seed,
        "wall_s": wall,
        "trial_results": trial_rows(analyses["closed-loop"], analyses["open-loop"], trials["closed-loop"]),
        "model_results": [with_difference(r) for r in model_results()],
        "trials": {m: [str(p.relative_to(out)) for p in ps] for m, ps in trials.items()},
        "figures": [str(p.relative_to(out)) for p in figures],
        "stops": stops,
        "open_loop_max_force_n": OPEN_LOOP_MAX_FORCE_N,
    }
    report_json = out / "report.json"
    report_md = out / "report.md"
    report_json.write_text(json.dumps(doc, indent=1, default=str))
    report_md.write_text(render_markdown(doc))
    echo(
        f"wrote {report_md}, {report_json}, {len(figures)} figures in {out / 'figures'}, "
        f"{sum(len(v) for v in trials.values())} trial files in {out / 'trials'} ({time.perf_counter() - t0:.1f} s)"
    )
    return ReproduceResult(out, report_md, report_json, figures, trials, time.perf_counter() - t0)
