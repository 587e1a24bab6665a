"""The documentation site builds (issue #31): ``mkdocs build --strict`` over every page of
mkdocs.yml, its reference pages generated from the code (docs/hooks/reference.py), with no
warning, no broken link, no missing page and no page left out of the navigation (mkdocs.yml
``validation`` makes each of those a warning, and ``--strict`` a failure). It ran as a step of
.ci/run after both pytest runs, as ``mkdocs build --strict --quiet``: MkDocs 1.6 counts the
warnings that abort a strict build from the log records it emits, and ``--quiet`` drops the
warnings before they are counted, so a broken link passed (exit 0, seen 2026-12-22). Here it
runs without ``--quiet``, beside the other tests of the parallel run, and a page with a broken
link fails it (:func:`test_a_broken_link_fails_the_build`)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def build(config: Path, site: Path) -> subprocess.CompletedProcess[str]:
    """``mkdocs build --strict`` of ``config`` into ``site`` (no ``--quiet``: see above)."""
    # NO_MKDOCS_2_WARNING: mkdocs-material's banner about MkDocs 2.0 on every build, not a
    # finding about these pages
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    return subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(config), "--site-dir", str(site)],
        cwd=config.parent,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def warnings(res: subprocess.CompletedProcess[str]) -> str:
    return "\n".join(line for line in (res.stdout + res.stderr).splitlines() if "WARNING" in line or "Abort" in line)


def test_the_site_builds_strict(tmp_path: Path) -> None:
    site = tmp_path / "site"
    res = build(ROOT / "mkdocs.yml", site)
    assert res.returncode == 0, f"mkdocs build --strict exited {res.returncode}:\n{warnings(res) or res.stderr[-3000:]}"
    assert (site / "index.html").is_file()
    assert (site / "reference" / "cli" / "index.html").is_file()  # a generated page


def test_a_broken_link_fails_the_build(tmp_path: Path) -> None:
    """The same build of a copy of the site whose home page links to a page that does not exist."""
    copy = tmp_path / "repo"
    copy.mkdir()
    shutil.copy(ROOT / "mkdocs.yml", copy / "mkdocs.yml")
    shutil.copytree(ROOT / "docs", copy / "docs")
    shutil.copytree(ROOT / "exo_cli", copy / "exo_cli", ignore=shutil.ignore_patterns("__pycache__"))
    index = copy / "docs" / "index.md"
    index.write_text(index.read_text(encoding="utf-8") + "\n[gone](no-such-page.md)\n", encoding="utf-8")
    res = build(copy / "mkdocs.yml", tmp_path / "site")
    assert res.returncode != 0
    assert "no-such-page.md" in warnings(res)
