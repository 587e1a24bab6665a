"""``exo run-trial``: run a protocol on the simulated plant or the rig, one file per subject."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path

import typer

from exo_cli.cli.common import user_errors


class PlantKind(StrEnum):
    sim = "sim"
    rig = "rig"


class ControlMode(StrEnum):
    closed = "closed-loop"
    open = "open-loop"


def run_trial(
    protocol: Path = typer.Argument(..., help="Protocol TOML file, e.g. protocols/stoop-8s.toml."),
    subject: str = typer.Option("all", "--subject", "-s", help="Subject id from the protocol, or 'all'."),
    mode: ControlMode | None = typer.Option(None, "--mode", help="Override the protocol's control mode."),
    cycles: int | None = typer.Option(None, "--cycles", min=1, help="Override the number of stoop cycles."),
    seed: int = typer.Option(0, "--seed", min=0, help="Random seed of the simulated plant."),
    out: Path = typer.Option(Path("trials"), "--out", "-o", help="Folder for the trial files."),
    force: bool = typer.Option(False, "--force", help="Overwrite existing trial files."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar; print only the result lines."),
    plant: PlantKind = typer.Option(PlantKind.sim, "--plant", help="Simulated plant or the real rig."),
    rig: Path | None = typer.Option(None, "--rig", help="Rig configuration TOML (with --plant rig)."),
    fsync: bool = typer.Option(False, "--fsync", help="fsync after every flush (survives a power cut)."),
    fault: list[str] = typer.Option(
        [], "--fault", help=r"Simulated plant: inject KIND@TIME\[:VALUE] (repeatable); see `exo faults`."
    ),
) -> None:
    """Run PROTOCOL and write one exo-trial/1 HDF5 file per subject.

    Exit status: 0 complete; 2 bad input, or files that would not fit
    on the disk (refused before anything is written); 3 a safety stop;
    4 the files could not be written (a full disk: the motor stopped
    first, each file closed aborted with the samples of its last flush);
    130 stopped by Ctrl-C or SIGTERM.
    """
    from exo_cli.cli.run_view import run_trial_command

    code = run_trial_command(
        protocol=protocol,
        subject=subject,
        mode=mode.value if mode else None,
        cycles=cycles,
        seed=seed,
        out=out,
        force=force,
        quiet=quiet,
        plant=plant.value,
        rig=rig,
        fsync=fsync,
        faults=fault,
    )
    if code:
        raise typer.Exit(code)


def tune() -> None:
    """Print the PID force-loop gains of the design rule, with crossover and margins."""
    from exo_cli.control.tuning import PidDesignInputs, design_pid

    d = PidDesignInputs()
    r = design_pid(d)
    typer.echo(
        "PID design rule (exo_cli/control/tuning.py): PI, zero at "
        f"{d.integral_ratio:g} x crossover, {d.phase_margin_deg:g} deg phase margin at the stiffest point"
    )
    typer.echo(f"  series stiffness      {r.series_stiffness_n_per_m / 1000:.2f} N/mm")
    typer.echo(f"  crossover             {r.crossover_rad_s:.1f} rad/s ({r.crossover_rad_s / 6.2832:.2f} Hz)")
    typer.echo(f"  gain margin           {r.gain_margin_db:.1f} dB")
    typer.echo(f"  kp_rad_s_per_n        {r.kp_rad_s_per_n:.4g}")
    typer.echo(f"  ki_rad_s2_per_n       {r.ki_rad_s2_per_n:.4g}")
    typer.echo(f"  kd_rad_per_n          {r.kd_rad_per_n:.4g}")


def faults() -> None:
    """List the faults the simulated plant can inject (run-trial --fault)."""
    from exo_cli.plant.sim.faults import FAULT_KINDS

    for kind, text in FAULT_KINDS.items():
        typer.echo(f"{kind:22s} {text}")


def register(app: typer.Typer) -> None:
    app.command("run-trial")(user_errors(run_trial))
    app.command("tune")(user_errors(tune))
    app.command("faults")(user_errors(faults))
