"""The list of command modules; each has ``register(app)``. Keep these imports light."""

from __future__ import annotations

from collections.abc import Callable
from importlib import import_module
from typing import Any

_MODULES = (
    "run_cmd",
    "analyze_cmd",
    "plot_cmd",
    "reproduce_cmd",
    "model_cmd",
    "inspect_cmd",
    "emulate_cmd",
    "check_cmd",
    "sweep_cmd",
    "import_cmd",
    "export_cmd",
    "attach_cmd",
    "identify_cmd",
    "replay_cmd",
    "watch_cmd",
    "study_cmd",
)


def _load() -> list[Callable[[Any], None]]:
    out: list[Callable[[Any], None]] = []
    for name in _MODULES:
        try:
            module = import_module(f"exo_cli.cli.{name}")
        except ModuleNotFoundError as err:
            if err.name == f"exo_cli.cli.{name}":
                continue  # a command not written yet
            raise
        out.append(module.register)
    return out


REGISTRY = _load()
