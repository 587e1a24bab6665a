"""``exo study``: plan, run, follow and analyse a study (design/study.md). Thin: the work is in
exo_cli/study/; heavy imports stay inside the commands."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from exo_cli.cli.common import user_errors

study_app = typer.Typer(
    no_args_is_help=True,
    help="Studies: subjects x conditions in a counterbalanced plan, resumable runs, repeated-measures statistics.",
)


def register(app: typer.Typer) -> None:
    app.add_typer(study_app, name="study", help="Plan, run, follow and analyse a study (exo-study/1).")


@study_app.command("init")
@user_errors
def init(
    study: Path = typer.Argument(..., help="The study file (exo-study/1 TOML)."),
    out: Path = typer.Option(..., "--out", "-o", help="The study folder to write (or update)."),
    simulate_subjects: int | None = typer.Option(
        None, "--simulate-subjects", min=1, max=999, help="Plan N codes (P01...) when the file lists none."
    ),
) -> None:
    """Validate STUDY and every condition's protocol, write the study folder and print the plan.

    On an existing study folder the edit is accepted only if no row that already has a trial
    changes (adding subjects is fine); the previous study file is kept under history/.
    """
    from exo_cli.study.create import init_study
    from exo_cli.study.plan import plan_text

    res = init_study(study, out, simulate_subjects=simulate_subjects)
    typer.echo(plan_text(res.plan, res.loaded.study.order.design))
    if res.updated:
        added = f"; subjects added: {', '.join(res.added)}" if res.added else ""
        typer.echo(f"{out}: study updated{added}")
    else:
        typer.echo(f"{out}: study folder written ({len(res.plan.rows)} planned trials)")


@study_app.command("plan")
@user_errors
def plan(
    study: Path = typer.Argument(..., help="A study folder, or a study file (checked, nothing written)."),
    simulate_subjects: int | None = typer.Option(
        None, "--simulate-subjects", min=1, max=999, help="With a study file: plan N codes (P01...)."
    ),
) -> None:
    """Print the plan of a study folder (its plan.tsv), or of a study file before init."""
    from exo_cli.study.plan import plan_text

    if study.is_file():
        from exo_cli.study.create import preview

        loaded, p = preview(study, simulate_subjects=simulate_subjects)
        typer.echo(plan_text(p, loaded.study.order.design))
        return
    from exo_cli.study.folder import open_study

    state = open_study(study)
    typer.echo(plan_text(state.plan, state.loaded.study.order.design))


@study_app.command("run")
@user_errors
def run(
    study_dir: Path = typer.Argument(..., help="The study folder."),
    plant: str = typer.Option("sim", "--plant", help="sim (simulated subjects) or rig."),
    rig: Path | None = typer.Option(None, "--rig", help="Rig configuration TOML (with --plant rig)."),
    subject: str | None = typer.Option(None, "--subject", "-s", help="Run only this subject's rows."),
    operator: bool = typer.Option(False, "--operator", help="Ask the operator before each trial (always on the rig)."),
    answers: Path | None = typer.Option(
        None, "--answers", help="Read the operator's answers from this file, one per line (else the terminal)."
    ),
    limit: int | None = typer.Option(None, "--limit", min=1, help="Run at most this many trials."),
) -> None:
    """Run the next planned trials in order; resumes wherever a previous run stopped.

    The operator answers: ready, skip REASON, withdraw REASON or quit (each recorded in
    decisions.tsv). Exit status: 0 the trials ran; 2 bad input; 3 a row stopped repeatedly;
    130 stopped by Ctrl-C or SIGTERM (the trial's file is kept, aborted).
    """
    from exo_cli.study.runner import line_asker, run_study

    ask_fn = None
    if answers is not None:
        try:
            text = answers.read_text(encoding="utf-8")
        except OSError as err:
            from exo_cli.errors import ConfigError

            raise ConfigError(f"{answers}: cannot be read ({err.strerror}).") from None
        ask_fn = line_asker(iter(text.splitlines()), typer.echo)
    elif operator or plant == "rig":
        ask_fn = input if sys.stdin.isatty() else line_asker(iter(sys.stdin.readline, ""), typer.echo)
    report = run_study(
        study_dir,
        plant=plant,
        rig=rig,
        subject=subject,
        operator=operator or answers is not None,
        ask=ask_fn,
        say=typer.echo,
        limit=limit,
    )
    done = sum(1 for _, _, s in report.ran if s == "complete")
    typer.echo(f"{len(report.ran)} trial(s) run, {done} complete")
    if report.stopped:
        typer.echo(f"stopped: {report.stopped}", err=True)
    if report.exit_code:
        raise typer.Exit(report.exit_code)


@study_app.command("status")
@user_errors
def status(
    study_dir: Path = typer.Argument(..., help="The study folder."),
    as_json: bool = typer.Option(False, "--json", help="One JSON document (exo-study-status/1)."),
) -> None:
    """Per subject and condition: done / aborted / crashed / pending / skipped / withdrawn, and the rest time left."""
    from exo_cli.study.status import status_doc, status_text

    doc = status_doc(study_dir)
    if as_json:
        import json

        typer.echo(json.dumps(doc, indent=2))
    else:
        typer.echo(status_text(doc))


@study_app.command("analyze")
@user_errors
def analyze(
    study_dir: Path = typer.Argument(..., help="The study folder."),
    out: Path = typer.Option(..., "--out", "-o", help="The results folder (new)."),
    no_figures: bool = typer.Option(False, "--no-figures", help="Tables and report only."),
) -> None:
    """Tidy table, per-subject means, group summaries, statistics, model beside measurement, figures."""
    from exo_cli.study.analysis import analyze_study, stats_table

    an = analyze_study(study_dir, out, figures=not no_figures)
    typer.echo("\n".join(stats_table(an.doc)))
    for n in an.doc["notes"]:
        typer.echo(f"note: {n}", err=True)
    typer.echo(
        f"{out}: report.md, report.json, tidy.parquet, tidy.csv, subject_means.csv"
        + (", figures/" if not no_figures else "")
    )


@study_app.command("power")
@user_errors
def power(
    conditions: int = typer.Option(3, "--conditions", "-m", min=2, help="Number of conditions."),
    eta_squared: float | None = typer.Option(None, "--eta-squared", help="rm-ANOVA effect: partial eta squared."),
    d: float | None = typer.Option(None, "--d", help="Paired t effect: Cohen's d_z."),
    subjects: int | None = typer.Option(None, "--subjects", "-n", min=2, help="Planned subjects: the smallest effect."),
    corr: float = typer.Option(0.5, "--corr", help="Correlation among the repeated measures."),
    epsilon: float = typer.Option(1.0, "--epsilon", help="Sphericity epsilon (1: sphericity holds)."),
    alpha: float = typer.Option(0.05, "--alpha"),
    power_: float = typer.Option(0.8, "--power"),
    pilot: Path | None = typer.Option(None, "--pilot", help="A pilot study folder: use its observed effects."),
    as_json: bool = typer.Option(False, "--json", help="One JSON document."),
) -> None:
    """Subjects needed for an effect size, or the smallest effect the planned subjects detect."""
    import json

    from exo_cli.study.power import needed, pilot_effects, power_text

    doc: object
    if pilot is not None:
        doc = pilot_effects(pilot, alpha=alpha, power=power_)
    else:
        doc = needed(
            conditions=conditions,
            eta_squared=eta_squared,
            d=d,
            subjects=subjects,
            corr=corr,
            epsilon=epsilon,
            alpha=alpha,
            power=power_,
        )
    typer.echo(json.dumps(doc, indent=2) if as_json else power_text(doc))  # type: ignore[arg-type]


@study_app.command("export")
@user_errors
def export(
    study_dir: Path = typer.Argument(..., help="The study folder."),
    fmt: str = typer.Option("bids", "--format", help="bids (EMG as BDF, trunk motion as Motion-BIDS)."),
    out: Path = typer.Option(..., "--out", "-o", help="The new dataset folder."),
) -> None:
    """Export the study's complete trials as a BIDS dataset (needs the bids extra)."""
    from exo_cli.errors import ConfigError
    from exo_cli.study.bids import export_bids

    if fmt != "bids":
        raise ConfigError(f"--format must be bids, not {fmt!r}.")
    res = export_bids(study_dir, out)
    typer.echo(f"{out}: {len(res['emg'])} EMG recordings, {len(res['motion'])} motion recordings")
    for n in res["notes"]:
        typer.echo(f"note: {n}", err=True)
