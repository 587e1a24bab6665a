"""``exo emulate-rig``: the rig emulator as a process, to dry-run a rig file before anyone wears
the device.

It opens the bus that the rig file's ``[can]`` names (an interface that crosses processes:
``exo_unix``, ``udp_multicast``, ``socketcan`` on a vcan or a real adapter in loopback), creates a
pseudo-terminal for the IMU (or writes to ``--imu-port``), prints the port to put in the rig
file's ``[imu] port`` (``--imu-link`` makes a stable symlink to it), and answers like the drive
of ``design/rig-interface.md`` with the protocol's simulated subject inside, until Ctrl-C.
python-can, cantools and pyserial are imported only when the command runs.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from typing import Any

import typer

from exo_cli.cli.common import user_errors
from exo_cli.errors import ConfigError


def _parse_fault(text: str) -> tuple[str, float]:
    name, _, at = text.partition("@")
    try:
        return name.strip(), float(at) if at else 0.0
    except ValueError:
        raise ConfigError(f"--fault {text!r}: give NAME@SECONDS, e.g. drive_silent@3.0.") from None


def emulate_rig(
    rig: Path = typer.Option(..., "--rig", help="Rig configuration TOML: its \\[can] bus is the one emulated."),
    protocol: Path = typer.Option(..., "--protocol", "-p", help="Protocol TOML: the simulated subject inside."),
    subject: str = typer.Option(..., "--subject", "-s", help="Subject id from the protocol."),
    seed: int = typer.Option(0, "--seed", min=0, help="Random seed of the simulated subject."),
    imu_port: str | None = typer.Option(
        None, "--imu-port", help="Write IMU frames to this existing serial port instead of a new pseudo-terminal."
    ),
    imu_link: Path | None = typer.Option(
        None, "--imu-link", help="Make this path a symlink to the pseudo-terminal (a stable \\[imu] port)."
    ),
    fault: list[str] = typer.Option(
        [], "--fault", help="Inject NAME@SECONDS after the drive is enabled (repeatable); see --list-faults."
    ),
    list_faults: bool = typer.Option(False, "--list-faults", help="List the fault switches and exit."),
    duration_s: float | None = typer.Option(
        None, "--duration", min=0.1, help="Stop after this many seconds (default: until Ctrl-C)."
    ),
    watchdog_ms: float = typer.Option(
        20.0,
        "--watchdog-ms",
        min=1.0,
        max=1000.0,
        help="The drive's command watchdog (rig-interface.md: 20 ms; the ODrive's axis watchdog; a CiA 402 "
        "drive's heartbeat consumer time comes from the rig file). Longer only on a computer that stalls for "
        "longer (python -m exo_cli.rig.stall_probe).",
    ),
    inverted: bool = typer.Option(
        False,
        "--inverted",
        help="Emulate a rig wired the other way round: positive velocity and current pay cable out "
        "(the rig file then needs \\[drive] direction = -1).",
    ),
    drive: str | None = typer.Option(
        None,
        "--drive",
        help="The drive's protocol: exo-rig-v1, cia402 or odrive-cansimple (default: the rig file's "
        "\\[drive] protocol).",
    ),
) -> None:
    """Emulate the rig (drive on CAN, IMU on a serial line) for `exo run-trial --plant rig`."""
    from exo_cli.protocol import load_protocol
    from exo_cli.rig.config import load_rig_file
    from exo_cli.rig.drive import open_bus
    from exo_cli.rig.drives.config import PROTOCOLS
    from exo_cli.rig.emulator import RigEmulator

    if drive is not None and drive not in PROTOCOLS:
        raise ConfigError(f"--drive {drive!r}: unknown protocol (known: {', '.join(PROTOCOLS)}).")
    if list_faults:
        for name in _faults_of(drive or "exo-rig-v1"):
            typer.echo(name)
        return
    rig_file = load_rig_file(rig)
    cfg = rig_file.config
    protocol_name = drive or cfg.drive.protocol
    if protocol_name != cfg.drive.protocol:
        raise ConfigError(
            f'{rig}: drive.protocol is "{cfg.drive.protocol}" but --drive is {protocol_name}: the host would not '
            "talk to this emulator; make them the same."
        )
    known_faults = _faults_of(protocol_name)
    if cfg.can.interface == "virtual":
        raise ConfigError(
            f'{rig}: can.interface "virtual" does not cross processes; for a dry run in another '
            "process use exo_unix or udp_multicast (or the RigEmulator test fixture in the same process)."
        )
    faults = [_parse_fault(f) for f in fault]
    for name, _ in faults:
        if name not in known_faults:
            raise ConfigError(f"--fault {name!r}: unknown fault switch (known: {', '.join(known_faults)}).")
    proto = load_protocol(protocol)
    subj = proto.subject(subject)
    bus = open_bus(cfg.can, source=str(rig))
    common: dict[str, Any] = {
        "seed": seed,
        "imu_rate_hz": cfg.imu.rate_hz,
        "imu_port": imu_port,
        "imu_baudrate": cfg.imu.baudrate,
        "own_bus": True,
        "direction": -1 if inverted else 1,
    }
    emu: RigEmulator
    if protocol_name == "cia402":
        from exo_cli.rig.emulators.cia402 import Cia402Emulator, check_rig_matches

        assert cfg.drive.cia402 is not None
        for line in check_rig_matches(rig_file):
            typer.echo(line)
        emu = Cia402Emulator(bus, proto, subj, node_id=cfg.drive.cia402.node_id, **common)
    elif protocol_name == "odrive-cansimple":
        from exo_cli.rig.emulators.odrive import OdriveEmulator

        assert cfg.drive.odrive is not None
        emu = OdriveEmulator(
            bus, proto, subj, node_id=cfg.drive.odrive.node_id, watchdog_timeout_s=watchdog_ms / 1e3, **common
        )
    else:
        emu = RigEmulator(bus, proto, subj, watchdog_s=watchdog_ms / 1e3, **common)
    for name, at in faults:
        emu.inject_after_enable(name, at)
    if imu_link is not None and imu_port is None:
        if imu_link.is_symlink():
            imu_link.unlink()
        elif imu_link.exists():
            emu.close()
            raise ConfigError(f"{imu_link}: exists and is not a symlink; not replacing it.")
        os.symlink(emu.imu_port, imu_link)
    stop = {"now": False}

    def _handle(signum: int, frame: object) -> None:
        stop["now"] = True

    previous = signal.signal(signal.SIGTERM, _handle)
    emu.start()
    port = str(imu_link) if imu_link is not None and imu_port is None else emu.imu_port
    typer.echo(
        f"rig emulator ({protocol_name}): drive on {cfg.can.interface} channel {cfg.can.channel}, IMU on {port}"
        + (" (inverted: positive velocity and current pay cable out)" if inverted else "")
    )
    if port != cfg.imu.port:
        typer.echo(f'set [imu] port = "{port}" in {rig} (it says "{cfg.imu.port}")')
    typer.echo("waiting for exo run-trial --plant rig; Ctrl-C to stop")
    t_end = None if duration_s is None else time.monotonic() + duration_s
    sessions = 0
    reported: dict[str, float] = {}
    try:
        while not stop["now"] and (t_end is None or time.monotonic() < t_end):
            time.sleep(0.1)
            st = emu.stats
            if st.sessions != sessions:
                sessions = st.sessions
                typer.echo(f"session {sessions}: the host is commanding the drive", err=False)
            for name, t in list(st.injected.items()):
                if reported.get(name) != t:
                    reported[name] = t
                    typer.echo(f"session {sessions}: injected {name}")
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        emu.close()
        if imu_link is not None and imu_port is None and imu_link.is_symlink():
            imu_link.unlink()
    st = emu.stats
    typer.echo(
        f"stopped: {st.commands} commands, {st.replies} replies, {st.watchdog_trips} watchdog trips, "
        f"{st.imu_frames} IMU frames"
    )


def _faults_of(protocol: str) -> tuple[str, ...]:
    """The fault switches of the emulator of ``protocol``."""
    if protocol == "cia402":
        from exo_cli.rig.emulators.cia402 import FAULTS as CIA_FAULTS

        return tuple(CIA_FAULTS)
    if protocol == "odrive-cansimple":
        from exo_cli.rig.emulators.odrive import FAULTS as ODRIVE_FAULTS

        return tuple(ODRIVE_FAULTS)
    from exo_cli.rig.emulator import FAULTS as RIG_FAULTS

    return tuple(RIG_FAULTS)


def register(app: typer.Typer) -> None:
    app.command("emulate-rig")(user_errors(emulate_rig))
