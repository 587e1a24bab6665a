"""The import and export commands are listed and keep ``exo --help`` light (their heavy imports
happen inside the commands)."""

from __future__ import annotations

import subprocess
import sys

from typer.testing import CliRunner

from exo_cli.cli.main import app


def test_commands_are_listed() -> None:
    res = CliRunner().invoke(app, ["--help"])
    assert res.exit_code == 0 and "import" in res.output and "export" in res.output
    res = CliRunner().invoke(app, ["export", "--help"])
    assert res.exit_code == 0 and "--mat-version" in res.output and "--with-map" in res.output


def test_help_imports_nothing_heavy() -> None:
    code = (
        "import sys; import exo_cli.cli.import_cmd, exo_cli.cli.export_cmd; "
        "print(','.join(m for m in ('scipy', 'pandas', 'h5py', 'pynwb', 'exo_cli.io.importer') if m in sys.modules))"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip() == ""
