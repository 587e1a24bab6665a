"""Drive links behind one interface (:class:`~exo_cli.rig.drives.base.DriveBackend`), chosen by the
rig file's ``[drive] protocol`` (``design/drives.md``): ``exo-rig-v1`` (the paper's board,
``design/rig-interface.md``), ``cia402`` (CANopen, through the ``canopen`` library),
``odrive-cansimple`` (ODrive's CAN Simple protocol, from its DBC file)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from exo_cli.rig.config import RigFile
    from exo_cli.rig.drives.base import DriveBackend


def open_drive(rig: RigFile, bus: Any, *, reset_fault: bool = False) -> DriveBackend:
    """The drive link the rig file's ``[drive] protocol`` names, on ``bus`` (not started);
    ``reset_fault``: the operator confirmed that a drive found in fault may be reset (CiA 402)."""
    import importlib

    from exo_cli.errors import ConfigError

    protocol = rig.config.drive.protocol
    module, cls = BACKENDS[protocol]
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as err:
        if err.name != module:
            raise
        raise ConfigError(f'{rig.path}: drive.protocol "{protocol}" is not built into this version.') from None
    kwargs = {"reset_fault": True} if reset_fault and protocol == "cia402" else {}
    backend: DriveBackend = getattr(mod, cls)(bus, rig, **kwargs)
    return backend


#: protocol -> (module, class); each class takes (bus, rig file)
BACKENDS = {
    "exo-rig-v1": ("exo_cli.rig.drives.exo_rig_v1", "ExoRigV1Link"),
    "cia402": ("exo_cli.rig.drives.cia402", "Cia402Link"),
    "odrive-cansimple": ("exo_cli.rig.drives.odrive", "OdriveLink"),
}
