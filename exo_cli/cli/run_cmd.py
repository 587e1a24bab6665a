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
    plant_params: list[str] = typer.Option(
        [],
        "--plant-params",
        help="Simulated plant: a plant file (exo-plant/1) over the protocol's [plant]: PATH for every subject, "
        "or ID=PATH for one (repeatable; a subject's own file wins over a bare PATH).",
        metavar="[ID=]PLANT.toml",
    ),
    set_: list[str] = typer.Option(
        [], "--set", help="Override a protocol key, KEY=VALUE (repeatable), e.g. timing.rest_s=10."
    ),
    no_stream: bool = typer.Option(False, "--no-stream", help="No LSL outlet (the signals and markers of the trial)."),
    stream_decimate: int | None = typer.Option(
        None, "--stream-decimate", min=1, max=1000, help="Stream every N-th tick (default: protocol stream.decimate)."
    ),
    stream_wait: float = typer.Option(
        0.0, "--stream-wait", min=0.0, max=20.0, help="Wait up to this long (s) for an LSL receiver before starting."
    ),
    realtime: bool = typer.Option(False, "--realtime", help="Simulated plant: run at 1x (for exo watch and LSL)."),
    reset_drive_fault: bool = typer.Option(
        False,
        "--reset-drive-fault",
        help="The rig's drive is in fault and its cause is found: reset it at start-up (CiA 402; never automatic).",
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
        plant_params=plant_params,
        sets=set_,
        stream=not no_stream,
        stream_decimate=stream_decimate,
        stream_wait_s=stream_wait,
        realtime=realtime,
        reset_drive_fault=reset_drive_fault,
    )
    if code:
        raise typer.Exit(code)


def tune(
    plant_params: Path | None = typer.Option(
        None, "--plant-params", help="Plant file (exo-plant/1, e.g. from `exo identify`): tune on its plant."
    ),
    protocol: Path | None = typer.Option(
        None, "--protocol", help="With --plant-params: show this protocol's gains on the same plant."
    ),
    out: Path | None = typer.Option(
        None, "--out", "-o", help="With --protocol: write a copy of it with the tuned [controller.pid] gains."
    ),
    force: bool = typer.Option(False, "--force", help="Overwrite --out and the figures if they exist."),
    operating_force: float = typer.Option(
        200.0, "--operating-force", min=1.0, max=1500.0, help="Peak force (N) the loop is designed at."
    ),
    figures: Path | None = typer.Option(None, "--figures", help="Draw the Bode plot (loop-bode.png/.pdf) here."),
    recording: Path | None = typer.Option(
        None, "--recording", help="The trial the check replays (default: the plant file's source beside it)."
    ),
    write_even_if_worse: bool = typer.Option(
        False, "--write-even-if-worse", help="Write --out even when the check predicts the tuned gains worse."
    ),
) -> None:
    """Print the PID force-loop gains of the design rule, with crossover and margins.

    With --plant-params the rule runs on that plant (its stiffness at the operating force, its
    delays, filter and velocity loop) and the margins are also computed on the plant's own loop
    (python-control, exo_cli/control/loop_model.py); --protocol adds its gains on the same plant
    and --out writes a copy of it with only the gains changed (never over a file without --force).
    """
    from exo_cli.cli.tune_view import tune_command

    tune_command(
        plant_params=plant_params,
        protocol_path=protocol,
        out=out,
        force=force,
        operating_force_n=operating_force,
        figures=figures,
        recording=recording,
        write_even_if_worse=write_even_if_worse,
    )


def faults() -> None:
    """List the faults the simulated plant can inject (run-trial --fault)."""
    from exo_cli.plant.sim.faults import FAULT_KINDS

    for kind, text in FAULT_KINDS.items():
        typer.echo(f"{kind:22s} {text}")


def register(app: typer.Typer) -> None:
    app.command("run-trial")(user_errors(run_trial))
    app.command("tune")(user_errors(tune))
    app.command("faults")(user_errors(faults))
