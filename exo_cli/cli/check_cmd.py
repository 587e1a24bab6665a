"""``exo check-machine [--rig RIG.toml]``: can this computer hold the rig's 1 kHz loop?

Measures the machine's timing floor (``exo_cli.rig.machine``: cyclictest at the rig file's
``[realtime]`` priority when it is installed, else the built-in stall probe), prints it, and says
plainly whether the rig file's drive and IMU timeouts hold on it, whether the floor alone meets
the absolute targets of issue 5, and what issue 13's targets for the loop come to here. Exit
status 0 when the timeouts hold, 1 when they do not (trials would stop on a healthy rig), 2 for
a bad rig file.
"""

from __future__ import annotations

from pathlib import Path

import typer

from exo_cli.cli.common import user_errors


def check_machine(
    rig: Path | None = typer.Option(
        None, "--rig", help="Rig configuration TOML: its \\[realtime] priority, CPU and \\[limits] timeouts."
    ),
    seconds: float = typer.Option(20.0, "--seconds", min=1.0, max=3600.0, help="How long to measure."),
) -> None:
    """Measure this machine's timing floor and say whether it can hold the rig's timeouts."""
    from exo_cli.rig.config import LimitsConfig, RealtimeConfig, load_rig_file
    from exo_cli.rig.machine import judge, measure_floor

    if rig is not None:
        cfg = load_rig_file(rig).config
        rt, limits, where = cfg.realtime, cfg.limits, str(rig)
    else:
        rt, limits, where = RealtimeConfig(), LimitsConfig(), "the defaults (no --rig)"
    typer.echo(f"measuring for {seconds:g} s ...")
    floor, why_not = measure_floor(seconds, rt.priority, rt.cpu, rt.lock_memory)
    if why_not:
        typer.echo(f"{why_not}: using the built-in stall probe instead")
    sched = f"SCHED_FIFO {floor.priority}" if floor.priority else "normal scheduling"
    cpu = f"CPU {floor.cpu}" if floor.cpu >= 0 else "any CPU"
    typer.echo(f"machine floor ({floor.source}, {sched}, {cpu}, {floor.samples} wake-ups of 1 ms):")
    us = floor.us
    typer.echo(
        f"  lateness median {us(floor.median_s)}, p99 {us(floor.p99_s)}, p99.9 {us(floor.p999_s)}, "
        f"max {us(floor.max_s)}; later than 1 ms: {floor.late_1ms} ({floor.late_per_10k:.1f} per 10 000)"
    )
    if floor.note:
        typer.echo(f"  ({floor.note})")
    verdict = judge(floor, {"drive timeout": limits.drive_timeout_s, "IMU timeout": limits.imu_timeout_s})
    typer.echo(f"timeouts of {where}:")
    for ok, line in verdict.timeouts:
        typer.echo(f"  {'yes' if ok else 'NO '}  {line}")
    typer.echo("issue 5's targets for the loop, which the floor alone must already meet:")
    for ok, line in verdict.absolute:
        typer.echo(f"  {'yes' if ok else 'NO '}  {line}")
    typer.echo(f"issue 13's targets for the loop on this machine: {verdict.loop_budget}")
    typer.echo("  (measure them with: python benchmarks/bench_rig_loop.py)")
    if verdict.holds_timeouts:
        typer.echo(
            f"verdict: in these {seconds:g} s this machine held the rig file's timeouts (a longer run, "
            "while the machine does what it will do during a trial, gives more confidence)."
        )
    else:
        typer.echo(
            f"verdict: this machine CANNOT hold the rig file's timeouts: in {seconds:g} s it stalled longer than "
            "them, so "
            "trials would stop on a healthy rig (a virtual machine? use a bare-metal PC, isolcpus=, "
            "or a PREEMPT_RT kernel)."
        )
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("check-machine")(user_errors(check_machine))
