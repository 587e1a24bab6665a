"""MkDocs hook: the reference pages are generated from the code at every build (commands from
the typer app, file keys from their schemas, the trial datasets, the analysis JSON), so a new
option or key appears without anyone editing a page. See refgen.py."""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).parent))

import refgen
from mkdocs.structure.files import File, Files

#: generated pages: path in the site -> the function that writes it
PAGES = {
    "reference/cli.md": refgen.cli_reference,
    "reference/protocol-keys.md": refgen.protocol_reference,
    "reference/rig-keys.md": refgen.rig_reference,
    "reference/plant-keys.md": refgen.plant_reference,
}
#: markers in hand-written pages, replaced by generated text
MARKERS = {
    "<!-- generated: trial datasets -->": refgen.trial_datasets,
    "<!-- generated: analysis json -->": refgen.analysis_json,
}


def on_files(files: Files, config: Any) -> Files:
    for uri, make in PAGES.items():
        files.append(File.generated(config, uri, content=make()))
    return files


def on_page_markdown(markdown: str, page: Any, config: Any, files: Files) -> str:
    for marker, make in MARKERS.items():
        if marker in markdown:
            markdown = markdown.replace(marker, make())
    return markdown


#: the package's docstrings use Sphinx roles (:func:`x`); mkdocstrings renders the name as code
#: and leaves the role's text in front of it
ROLE = re.compile(r":(?:func|class|mod|data|attr|meth|obj|exc):(?=<code>|`)")


def on_page_content(html: str, page: Any, config: Any, files: Files) -> str:
    return ROLE.sub("", html)
