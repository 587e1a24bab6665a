"""Where the files that ship with the project are: the bundled protocols and the paper's
published values. They live at the top of the repository (``protocols/``, ``data/``); an
installed package finds them under ``<prefix>/share/exo-cli/`` (``pyproject.toml`` installs
them there)."""

from __future__ import annotations

import sys
from pathlib import Path

from exo_cli.errors import ConfigError

_SOURCE_TREE = Path(__file__).resolve().parents[1]


def resource_path(kind: str, name: str) -> Path:
    """``kind`` is ``protocols`` or ``data``; the file's path, from a checkout or an install."""
    for base in (_SOURCE_TREE, Path(sys.prefix) / "share" / "exo-cli"):
        candidate = base / kind / name
        if candidate.is_file():
            return candidate
    raise ConfigError(f"{kind}/{name}: not found beside the package nor under {sys.prefix}/share/exo-cli.")
