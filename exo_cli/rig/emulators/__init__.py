"""Emulated drives of other protocols than exo-rig-v1 (design/drives.md), on the plant loop of
:mod:`exo_cli.rig.emulator`."""
