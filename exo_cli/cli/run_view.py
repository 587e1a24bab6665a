"""What ``exo run-trial`` shows: a progress bar (subject, cycle, phase) and one result line."""

from __future__ import annotations

import math
from pathlib import Path

import typer

from exo_cli.errors import ConfigError, ExoError

PHASES = {0: "flexion", 1: "extension", -1: "standing"}


def run_trial_command(
    *,
    protocol: Path,
    subject: str,
    mode: str | None,
    cycles: int | None,
    seed: int,
    out: Path,
    force: bool,
    quiet: bool,
    plant: str,
    rig: Path | None,
    fsync: bool,
    faults: list[str] | None = None,
    plant_params: list[str] | None = None,
    sets: list[str] | None = None,
    stream: bool = False,
    stream_decimate: int | None = None,
    stream_wait_s: float = 0.0,
    realtime: bool = False,
    reset_drive_fault: bool = False,
) -> int:
    from exo_cli.protocol.overrides import check_subjects_take, parse_assignments
    from exo_cli.protocol.plant_files import protocol_with_plant_files
    from exo_cli.run.cues import stderr_cue
    from exo_cli.run.session import SessionOptions, run_session

    if plant_params and plant != "sim":
        raise ConfigError("--plant-params sets the simulated plant's parameters; the rig is its own plant.")
    overrides = parse_assignments(sets or [])
    proto = protocol_with_plant_files(protocol, plant_params or [], overrides or None)
    subjects = list(proto.subjects) if subject == "all" else [proto.subject(subject)]
    check_subjects_take(overrides, subjects)
    from exo_cli.plant.sim.faults import parse_fault

    injected = [parse_fault(f) for f in faults or []]
    if injected and plant != "sim":
        raise ConfigError("--fault injects faults into the simulated plant only; use the rig emulator's switches.")
    if realtime and plant != "sim":
        raise ConfigError("--realtime paces the simulated plant; the rig always runs in real time.")
    if not stream and stream_decimate is not None:
        raise ConfigError("--stream-decimate needs the stream: drop --no-stream.")
    opts = SessionOptions(
        mode=mode,
        cycles=cycles,
        seed=seed,
        out=out,
        force=force,
        fsync=fsync,
        faults=injected,
        stream=stream,
        stream_decimate=stream_decimate,
        stream_wait_s=stream_wait_s,
        record_clock=True,
        realtime=realtime,
        cue=stderr_cue if plant == "rig" else None,  # the subject on the rig hears each cue
        cli={
            "subject": subject,
            "mode": mode,
            "cycles": cycles,
            "seed": seed,
            "plant": plant,
            "faults": faults or [],
            **({"plant_params": list(plant_params)} if plant_params else {}),
            "set": sets or [],
            "stream": stream,
            "stream_decimate": stream_decimate,
            "realtime": realtime,
        },
    )
    plant_obj = None
    if plant == "rig":
        if rig is None:
            raise ConfigError("--plant rig needs --rig RIG.toml (the rig configuration file).")
        try:
            from exo_cli.rig.session import open_rig_plant
        except ModuleNotFoundError:
            raise ExoError("the rig driver is not part of this version of exo-cli.") from None
        if len(subjects) != 1:
            raise ConfigError("--plant rig runs one subject at a time: give --subject ID.")
        plant_obj = open_rig_plant(rig, proto, subjects[0], cycles=cycles, reset_drive_fault=reset_drive_fault)
    elif rig is not None:
        raise ConfigError("--rig is only used with --plant rig.")
    n_cycles = cycles or proto.body.timing.cycles
    ids = ",".join(s.id for s in subjects)
    from exo_cli.stream.lsl import unavailable_reason

    why = unavailable_reason()
    if why is not None:  # one line; the trial runs without the stream
        typer.echo(f"note: no LSL stream and no /clock table: {why}.", err=True)
        opts.stream = opts.record_clock = False
    elif stream:
        names = ", ".join(f"exo-{proto.name}-{s.id}" for s in subjects)
        typer.echo(f"LSL stream: {names} (and -markers); exo watch to view it", err=True)

    def events(b: int | None, t: float, k: int, kind: str, msg: str) -> None:
        if kind != "tare":
            who = ids if b is None else subjects[b].id
            typer.echo(f"{kind} ({who}, t = {t:.3f} s): {msg}", err=True)

    if quiet:
        result = run_session(proto, subjects, opts, plant=plant_obj, on_event=events)
    else:
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        with Progress(
            TextColumn("[bold]{task.fields[who]}"),
            BarColumn(),
            TextColumn("cycle {task.fields[cycle]}/{task.fields[n]} {task.fields[phase]:<9}"),
            TimeRemainingColumn(),
            transient=False,
        ) as bar:
            total = proto.body.timing.n_ticks if cycles is None else None
            task = bar.add_task("trial", total=total or 1, who=ids, cycle="-", n=n_cycles, phase="standing")

            def progress(k: int, cycle: int, phase: int) -> None:
                bar.update(task, completed=k, cycle=cycle + 1 if cycle >= 0 else "-", phase=PHASES.get(phase, ""))

            if total is None:
                from dataclasses import replace

                t = proto.body.timing
                bar.update(task, total=replace(t, cycles=n_cycles).n_ticks)
            result = run_session(proto, subjects, opts, plant=plant_obj, progress=progress, on_event=events)
            bar.update(task, completed=bar.tasks[0].total, phase="done")
    from exo_cli.run.session import tracking_rmse
    from exo_cli.safety.supervisor import INTERRUPT

    for o in result.outcomes:
        status = o.status if not o.reason else f"{o.status}: {o.reason}"
        typer.echo(f"wrote {o.path} ({status}, {o.rows} samples)")
    rmse, peak, pct = tracking_rmse(result)
    head = f"{result.mode}, {len(subjects)} subject(s) x {n_cycles} cycles: "
    if proto.body.kind == "mvc":  # design/emg.md: an MVC trial never enables the drive
        typer.echo(f"MVC trial, {len(subjects)} subject(s) x {n_cycles} efforts: the drive stayed disabled throughout")
    elif math.isfinite(pct):
        typer.echo(f"{head}RMS tracking error {rmse:.2f} N ({pct:.2f} % of the {peak:.0f} N peak reference)")
    else:  # stopped before any cycle had a force reference
        typer.echo(f"{head}no tracking error: the trial stopped before any cycle with a force reference")
    tm = result.loop.timing
    if tm:
        typer.echo(
            f"timing: {tm['ticks']} ticks, lateness median {tm['lateness_median_s'] * 1e6:.0f} us, "
            f"p99 {tm['lateness_p99_s'] * 1e6:.0f} us, p99.9 {tm['lateness_p999_s'] * 1e6:.0f} us, "
            f"max {tm['lateness_max_s'] * 1e6:.0f} us, {tm['late_ticks']} later than one period"
        )
    stops = [s for s in result.loop.stops if s is not None]
    if any(s.code == INTERRUPT for s in stops):
        return 130
    return 3 if stops else 0
