"""The reference pages are generated from the code (docs/hooks/refgen.py): every command and
option of the typer app, every key of the schemas. A new option or key appears without anyone
editing a page."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import typer

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "docs" / "hooks"))

import refgen  # noqa: E402


def test_every_command_and_option_is_on_the_page() -> None:
    page = refgen.cli_reference()
    n_commands = n_options = 0
    for path, cmd in refgen.walk(refgen.cli_command()):
        assert f"## `{' '.join(path)}`" in page
        n_commands += 1
        for p in cmd.params:
            if getattr(p, "param_type_name", "") == "option" and not p.hidden:
                for opt in p.opts:
                    assert f"`{opt}`" in page, f"{' '.join(path)} {opt}"
                n_options += 1
    assert n_commands > 15 and n_options > 50


def test_a_new_option_appears() -> None:
    app = typer.Typer()

    @app.command()
    def frobnicate(
        count: int = typer.Option(3, "--count", help="How many times."),
        flavour: str = typer.Option("plain", "--flavour", help="Which flavour."),
    ) -> None:
        """Frobnicate the thing."""

    cmd = typer.main.get_command(app)
    text = refgen.command_section(("exo", "frobnicate"), cmd)
    assert "Frobnicate the thing." in text
    assert "| `--count` | integer | `3` | How many times. |" in text
    assert "| `--flavour` | text | `plain` | Which flavour. |" in text


def _leaves(cls: type, prefix: str = "") -> list[str]:
    out: list[str] = []
    hints = __import__("typing").get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            out += _leaves(tp, f"{prefix}{f.name}.")
        else:
            out.append(f"{prefix}{f.name}")
    return out


def test_every_plant_key_is_on_the_page() -> None:
    from exo_cli.plant_params import SimParams

    page = refgen.plant_reference()
    for key in _leaves(SimParams):
        table, _, name = key.rpartition(".")
        section = page.split(f"## `[{table}]`", 1)
        assert len(section) == 2, f"no table [{table}]"
        assert f"| `{name}` |" in section[1].split("\n## ", 1)[0], key


def test_protocol_and_rig_keys_with_units_and_defaults() -> None:
    proto = refgen.protocol_reference()
    assert "## `[timing]`" in proto and "| `rate_hz` | number | `1000` | Hz |" in proto
    assert "## `[[subjects]]`" in proto
    rig = refgen.rig_reference()
    assert "## `[can]`" in rig and "**required**" in rig
    assert "## `[realtime]`" in rig and "| `priority` | integer | `80` |" in rig


def test_trial_datasets_come_from_the_schema() -> None:
    from exo_cli.trial import schema

    text = refgen.trial_datasets()
    for c in (*schema.SIGNALS, *schema.TRUTH, *schema.TIMING):
        assert f"| `{c.name}` |" in text
