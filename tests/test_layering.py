"""The layers of exo_cli hold (import-linter, contracts in ``.importlinter``): cli above
everything; study above run; run above control, safety, rig and plant; plant and protocol below
them; trial and config at the bottom. Every package and top-level module is placed on purpose,
each package's ``__init__`` docstring says what it may import, and the check is shown to fail on
a deliberately wrong import in a patched copy of the package."""

from __future__ import annotations

import ast
import configparser
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / ".importlinter"
CONTRACT = "importlinter:contract:layers"

#: imports against the layers that are known and listed in .importlinter, to be mended by moving
#: code (see there); pinned here so that a new one is not waved through by editing one file
KNOWN_IGNORED = {
    "exo_cli.protocol.plant_files -> exo_cli.twin.plantfile",
    "exo_cli.control.plant_tuning -> exo_cli.twin.plantfile",
    "exo_cli.trial.writer_process -> exo_cli.stream.*",
    "exo_cli.analysis.sensitivity -> exo_cli.sweep.results",
}


def _contract() -> configparser.SectionProxy:
    parser = configparser.ConfigParser()
    parser.read(CONFIG)
    return parser[CONTRACT]


def _lines(value: str) -> list[str]:
    return [line.strip() for line in value.splitlines() if line.strip() and not line.strip().startswith("#")]


def layers() -> list[list[str]]:
    """The layers, top first, each a list of module names (``|`` and ``:`` separate siblings)."""
    return [[m.strip() for m in re.split(r"[|:]", line)] for line in _lines(_contract()["layers"])]


def lint(root: Path, config: Path) -> subprocess.CompletedProcess[str]:
    """lint-imports on the package found under ``root`` (its own interpreter, no cache)."""
    exe = Path(sys.executable).with_name("lint-imports")
    cmd = [str(exe)] if exe.exists() else [shutil.which("lint-imports") or "lint-imports"]
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run(
        [*cmd, "--config", str(config), "--no-cache"],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_the_layers_hold_on_the_code() -> None:
    res = lint(ROOT, CONFIG)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "1 kept, 0 broken" in res.stdout


def test_every_package_and_module_is_placed() -> None:
    placed = {m for layer in layers() for m in layer}
    pkg = ROOT / "exo_cli"
    found = {f"exo_cli.{p.name}" for p in pkg.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    found |= {f"exo_cli.{p.stem}" for p in pkg.glob("*.py") if p.stem not in ("__init__", "__main__")}
    assert found - placed == set(), "place these in .importlinter's layers (and say so in their docstring)"
    assert placed - found == set(), "these are in .importlinter's layers but not in exo_cli"


def test_the_known_exceptions_are_pinned() -> None:
    assert set(_lines(_contract()["ignored_imports"])) == KNOWN_IGNORED


def test_each_package_says_what_it_may_import() -> None:
    for layer in layers():
        for name in layer:
            init = ROOT / Path(*name.split(".")) / "__init__.py"
            if not init.exists():
                continue  # a top-level module, not a package
            doc = " ".join((ast.get_docstring(ast.parse(init.read_text())) or "").split())
            assert "May import" in doc, f"{init}: the docstring does not say what the package may import"


@pytest.fixture(scope="module")
def copy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy of the package and its contracts, to break on purpose."""
    root = tmp_path_factory.mktemp("layering")
    shutil.copytree(ROOT / "exo_cli", root / "exo_cli", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(CONFIG, root / ".importlinter")
    return root


@pytest.mark.parametrize(
    ("module", "source", "broken"),
    [
        # the bottom layer reaching for the top
        (
            "exo_cli/trial/_wrong.py",
            "from exo_cli.cli import common\n",
            "exo_cli.trial is not allowed to import exo_cli.cli",
        ),
        # the protocol depending on the simulated plant again (mended in issue #31), inside a function
        (
            "exo_cli/protocol/_wrong.py",
            "def f() -> None:\n    from exo_cli.plant.sim import params\n",
            "exo_cli.protocol is not allowed to import exo_cli.plant",
        ),
        # the supervisor and the controller stay independent
        (
            "exo_cli/safety/_wrong.py",
            "import exo_cli.control.controller\n",
            "exo_cli.safety is not allowed to import exo_cli.control",
        ),
    ],
)
def test_a_wrong_import_breaks_the_check(copy: Path, module: str, source: str, broken: str) -> None:
    wrong = copy / module
    wrong.write_text(source)
    try:
        res = lint(copy, copy / ".importlinter")
    finally:
        wrong.unlink()
    assert res.returncode != 0
    assert "0 kept, 1 broken" in res.stdout
    assert broken in res.stdout, res.stdout
    assert module.removesuffix(".py").replace("/", ".") in res.stdout  # it names the module


def test_the_unbroken_copy_passes(copy: Path) -> None:
    """The copy itself is sound: what breaks it above is the wrong import alone."""
    assert lint(copy, copy / ".importlinter").returncode == 0
