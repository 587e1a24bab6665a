"""``exo analyze FILES_OR_FOLDERS...``: every number of design/metrics.md, pooled, per file and per
cycle, as a table (default), one ``exo-analysis/1`` JSON document (``--json``) or a per-cycle CSV
(``--csv``). Heavy imports stay inside the command so that ``exo --help`` starts fast."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from exo_cli.cli.common import user_errors


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None:
        return "-"
    if isinstance(value, str):
        return value
    if isinstance(value, int):
        return str(value)
    return f"{value:.{digits}f}"


def _short_names(paths: list[str]) -> dict[str, str]:
    """File names when they are unique, else the paths as given."""
    names = {p: Path(p).name for p in paths}
    return names if len(set(names.values())) == len(names) else {p: p for p in paths}


def _print_tables(doc: dict[str, Any], show_cycles: bool) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console(highlight=False)
    if not console.is_terminal:
        console = Console(highlight=False, width=120)  # a pipe or a file: do not squeeze
    blocks = {"pooled": doc["pooled"]}
    if len(doc["by_mode"]) > 1:
        blocks.update(doc["by_mode"])
    rows: list[tuple[str, str, int, str]] = [
        # (section, key as in design/metrics.md and the JSON, digits, unit)
        ("tracking", "rmse_n", 2, "N"),
        ("tracking", "rmse_pct_peak", 2, "%"),
        ("tracking", "mae_n", 2, "N"),
        ("tracking", "max_abs_error_n", 2, "N"),
        ("tracking", "bias_n", 2, "N"),
        ("tracking", "peak_ref_n", 1, "N"),
        ("tracking", "rmse_law_n", 2, "N"),
        ("linearity.force", "slope_n", 1, "N"),
        ("linearity.force", "intercept_n", 2, "N"),
        ("linearity.force", "r2", 4, "1"),
        ("linearity.force_ref", "slope_n", 1, "N"),
        ("linearity.force_ref", "intercept_n", 2, "N"),
        ("linearity.force_ref", "r2", 4, "1"),
        ("linearity", "slope_ratio", 4, "1"),
        ("linearity", "design_stiffness_n", 1, "N"),
        ("linearity", "slope_deviation_pct", 2, "%"),
        ("hysteresis", "loop_area_an_mean", 1, "A N"),
        ("hysteresis", "loop_area_an_sd", 1, "A N"),
        ("hysteresis", "max_branch_gap_a", 3, "A"),
        ("hysteresis", "branch_ratio", 3, "1"),
        ("hysteresis", "higher_branch", 0, ""),
    ]
    table = Table(title="exo analyze (definitions: design/metrics.md)", title_justify="left")
    table.add_column("section")
    table.add_column("metric")
    for name, block in blocks.items():
        left = block.get("cycles_excluded", 0)
        out = f"\n({left} left out: non-finite)" if left else ""
        table.add_column(f"{name}\n{block['files']} files, {block['cycles']} cycles{out}", justify="right")
    table.add_column("unit")
    for section, key, digits, unit in rows:
        cells = []
        for block in blocks.values():
            node: Any = block
            for part in section.split("."):
                node = node[part]
            cells.append(_fmt(node.get(key), digits))
        table.add_row(section, key, *cells, unit)
    console.print(table)

    names = _short_names([f["path"] for f in doc["files"]])
    health = Table(title="Files: health", title_justify="left")
    for col in ("file", "mode", "status", "cycles", "samples", "duration s", "events", "late ticks"):
        health.add_column(col, justify="left" if col in ("file", "mode", "status") else "right")
    res = Table(title="Files: results", title_justify="left")
    for col in (
        "file",
        "RMSE N",
        "% peak",
        "bias N",
        "slope N",
        "R^2",
        "dev %",
        "loop A N",
        "gap A",
        "ratio",
        "higher",
    ):
        res.add_column(col, justify="left" if col in ("file", "higher") else "right")
    for f in doc["files"]:
        h = f["health"]
        timing = h.get("timing") or {}
        health.add_row(
            names[f["path"]],
            f["control_mode"],
            f["status"],
            str(f["complete_cycles"])
            if f.get("analysed_cycles", f["complete_cycles"]) == f["complete_cycles"]
            else f"{f['analysed_cycles']} of {f['complete_cycles']}",
            str(h["samples"]),
            _fmt(h["duration_s"], 1),
            str(len(h["events"])),
            _fmt(timing.get("late_ticks")) if timing else "-",
        )
        t, lin, hy = f["tracking"], f["linearity"], f["hysteresis"]
        res.add_row(
            names[f["path"]],
            _fmt(t["rmse_n"]),
            _fmt(t["rmse_pct_peak"]),
            _fmt(t["bias_n"]),
            _fmt(lin["force"]["slope_n"], 1),
            _fmt(lin["force"]["r2"], 4),
            _fmt(lin["slope_deviation_pct"]),
            _fmt(hy["loop_area_an_mean"], 1),
            _fmt(hy["max_branch_gap_a"], 3),
            _fmt(hy["branch_ratio"], 3),
            _fmt(hy["higher_branch"]),
        )
    console.print(health)
    console.print(res)
    if show_cycles and doc["cycles"]:
        cyc = Table(title="Cycles", title_justify="left")
        left_out = {(e["path"], e["cycle"]): e for e in doc.get("excluded_cycles", [])}
        cols = ["file", "cycle", "RMSE N", "% peak", "max|e| N", "loop A N", "gap A", "ratio", "higher"]
        for col in cols + (["left out because"] if left_out else []):
            cyc.add_column(col, justify="left" if col in ("file", "higher", "left out because") else "right")
        cycle_rows: list[tuple[str, int, dict[str, Any] | None]] = [(c["path"], c["cycle"], c) for c in doc["cycles"]]
        cycle_rows += [(e["path"], e["cycle"], None) for e in left_out.values() if e["path"] in names]
        cycle_rows.sort(key=lambda r: (r[0], r[1]))
        for path, cid, c in cycle_rows:
            if c is None:  # left out: say why in the row instead of blanks
                why = "; ".join(
                    f"{d['dataset']}: {d['count']} non-finite from "
                    + (
                        f"t = {d['first_time_s']:.3f} s"
                        if d["first_time_s"] is not None
                        else f"sample {d['first_sample']}"
                    )
                    for d in left_out[(path, cid)]["non_finite"]
                )
                cyc.add_row(names[path], str(cid), *["-"] * 7, why)
                continue
            t, hy = c["tracking"], c["hysteresis"]
            cyc.add_row(
                names[c["path"]],
                str(c["cycle"]),
                _fmt(t["rmse_n"]),
                _fmt(t["rmse_pct_peak"]),
                _fmt(t["max_abs_error_n"]),
                _fmt(hy["loop_area_an"], 1),
                _fmt(hy["max_branch_gap_a"], 3),
                _fmt(hy["branch_ratio"], 3),
                _fmt(hy["higher_branch"]),
                *([""] if left_out else []),
            )
        console.print(cyc)
    if doc.get("bench"):
        _print_bench(console, doc, names)
    grouped: dict[str, list[str]] = {}
    for note in doc["notes"]:
        grouped.setdefault(note["note"], []).append(note["path"])
    for text, where in grouped.items():
        files = [w for w in where if w]
        who = f" ({len(files)} file{'s' if len(files) != 1 else ''})" if files else ""
        console.print(f"note{who}: {text}")


#: the bench rows of the table: (block, key as in design/metrics.md and the JSON, digits, unit)
BENCH_ROWS: tuple[tuple[str, str, int, str], ...] = (
    ("frequency_response", "bandwidth_hz", 2, "Hz"),
    ("frequency_response", "phase_at_bandwidth_deg", 1, "deg"),
    ("frequency_response", "peak_db", 2, "dB"),
    ("frequency_response", "low_level_db", 2, "dB"),
    ("frequency_response", "counted_frequencies", 0, "1"),
    ("steps", "count", 0, "1"),
    ("steps", "rise_time_s_mean", 3, "s"),
    ("steps", "rise_time_s_sd", 3, "s"),
    ("steps", "overshoot_pct_mean", 1, "%"),
    ("steps", "overshoot_pct_sd", 1, "%"),
    ("steps", "settling_time_s_mean", 3, "s"),
    ("steps", "settling_time_s_sd", 3, "s"),
    ("steps", "steady_state_error_n_mean", 2, "N"),
    ("steps", "steady_state_error_n_sd", 2, "N"),
)


def _print_bench(console: Any, doc: dict[str, Any], names: dict[str, str]) -> None:
    """The bench block (design/metrics.md "Bench experiments"): pooled, then per bench file."""
    from rich.table import Table

    files = [f for f in doc["files"] if "bench" in f]
    blocks: list[tuple[str, dict[str, Any]]] = [(f"pooled\n{doc['bench']['files']} files", doc["bench"])]
    if len(files) > 1:
        blocks += [(names[f["path"]], f["bench"]) for f in files]
    table = Table(title="Bench experiments (design/metrics.md)", title_justify="left")
    table.add_column("section")
    table.add_column("metric", no_wrap=True)
    for title, _ in blocks:
        table.add_column(title, justify="right")
    table.add_column("unit")
    for section, key, digits, unit in BENCH_ROWS:
        if not any(b.get(section) for _, b in blocks):
            continue
        cells = [_fmt((b.get(section) or {}).get(key), digits) for _, b in blocks]
        table.add_row(section, key, *cells, unit)
    console.print(table)


def write_cycle_csv(doc: dict[str, Any], path: Path) -> None:
    """Write the per-cycle table (``CYCLE_COLUMNS``) to ``path`` via a temporary file, so that
    an interrupted write never leaves half a CSV under the final name."""
    import csv
    import os
    import tempfile

    from exo_cli.analysis.report import CYCLE_COLUMNS, cycle_rows

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", newline="", encoding="utf-8") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(CYCLE_COLUMNS))
            writer.writeheader()
            for row in cycle_rows(doc):
                writer.writerow({k: ("" if v is None else v) for k, v in row.items()})
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # mkstemp makes 0600; give a normal file's mode
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def register(app: typer.Typer) -> None:
    @app.command("analyze")
    @user_errors
    def analyze(
        paths: list[Path] = typer.Argument(
            ...,
            help="Trial files (.h5), or folders: every *.h5 inside, sorted; or one sweep table (.parquet).",
            show_default=False,
        ),
        json_out: bool = typer.Option(
            False, "--json", help="Print one exo-analysis/1 JSON document on stdout, only that."
        ),
        csv_path: Path | None = typer.Option(
            None, "--csv", help="Write the per-cycle table to this CSV file.", metavar="PATH"
        ),
        force: bool = typer.Option(False, "--force", help="Overwrite an existing --csv file."),
        sensitivity: bool = typer.Option(
            False,
            "--sensitivity",
            help="A Sobol' sweep table: first-order and total Sobol' indices with bootstrap 95 % CIs per outcome "
            "(SALib); --json for the exo-sensitivity/1 document.",
        ),
        cycles: bool = typer.Option(True, "--cycles/--no-cycles", help="Show the per-cycle table (terminal output)."),
        mvc: list[Path] = typer.Option(
            [],
            "--mvc",
            help="EMG: normalise by this MVC trial file (repeatable; default: the MVC files beside each trial).",
            metavar="FILE",
        ),
        compare: Path | None = typer.Option(
            None,
            "--compare",
            help="EMG: the unassisted trial; measured and predicted reductions of each file against it.",
            metavar="FILE",
        ),
    ) -> None:
        """Tracking error, virtual-spring linearity, cable hysteresis and trial health of trial
        files (design/metrics.md), pooled, per file and per cycle.

        Exit status 0 when every file was analysed, 1 when a file could not be (one line each
        on stderr), 2 for a path that does not exist.
        """
        import json

        from exo_cli.analysis.report import analyze_files, expand_paths
        from exo_cli.errors import OutputExistsError

        if sensitivity:  # Sobol' indices of a sweep table: exo_cli.analysis.sensitivity
            from exo_cli.cli.sensitivity_view import sensitivity_command

            sensitivity_command(paths, json_out=json_out, echo=typer.echo)
            return
        if any(p.suffix == ".parquet" for p in paths):  # a sweep table: exo_cli.sweep.summary
            from exo_cli.sweep.summary import analyze_sweep_command

            analyze_sweep_command(paths, json_out=json_out, csv_path=csv_path, echo=typer.echo)
            return
        files = expand_paths(paths)
        if csv_path is not None and csv_path.exists() and not force:
            raise OutputExistsError(f"{csv_path}: the file exists; use --force to overwrite it.")
        doc = analyze_files(files)
        from exo_cli.cli.emg_view import add_emg, print_emg

        add_emg(doc, mvc, compare)  # design/emg.md: raises (one sentence, exit 2) before anything is written
        for warning in doc["warnings"]:
            typer.echo(f"warning: {warning['message']}", err=True)
        if json_out:
            typer.echo(json.dumps(doc, indent=2, allow_nan=False))
        elif doc["files"]:  # nothing analysed: the reasons alone, no empty tables
            _print_tables(doc, cycles)
            print_emg(doc)
        if csv_path is not None:
            write_cycle_csv(doc, csv_path)
            if not json_out:
                typer.echo(f"wrote {csv_path} ({len(doc['cycles'])} cycles)")
        for problem in doc["problems"]:
            typer.echo(f"error: {problem['reason']}", err=True)
        if doc["problems"]:
            raise typer.Exit(1)
