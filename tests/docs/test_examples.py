"""Docs that cannot rot: every ```bash example in docs/ runs, in a fresh folder holding a copy of
the repository's protocols/, and must exit 0. The blocks of one page run in order in one folder
(a later block may use what an earlier one wrote). Blocks whose first line is ``# slow`` run only
with EXO_HEAVY=1 (marked slow); a fast block must not depend on a slow one."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from docs_examples import ROOT, Block, all_blocks, blocks, pages

HEAVY = bool(os.environ.get("EXO_HEAVY"))
BLOCK_TIMEOUT_S = 300


def page_ids() -> list[str]:
    return [p.relative_to(ROOT / "docs").as_posix() for p in pages() if blocks(p)]


def run_blocks(page_blocks: list[Block], folder: Path) -> None:
    shutil.copytree(ROOT / "protocols", folder / "protocols")
    env = {
        **os.environ,
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
        "MPLBACKEND": "Agg",
        "COLUMNS": "120",
    }
    for b in page_blocks:
        res = subprocess.run(
            ["bash", "-e", "-o", "pipefail", "-c", b.code],
            cwd=folder,
            env=env,
            capture_output=True,
            text=True,
            timeout=BLOCK_TIMEOUT_S,
            check=False,
        )
        assert res.returncode == 0, (
            f"docs/{b.page}:{b.line}: the example exited {res.returncode}\n--- code\n{b.code}"
            f"--- stdout\n{res.stdout[-2000:]}\n--- stderr\n{res.stderr[-2000:]}"
        )


@pytest.mark.parametrize("page", page_ids())
def test_fast_examples_run(page: str, tmp_path: Path) -> None:
    fast = [b for b in blocks(ROOT / "docs" / page) if not b.slow]
    if not fast:
        pytest.skip("only slow examples on this page")
    run_blocks(fast, tmp_path)


@pytest.mark.slow
@pytest.mark.skipif(not HEAVY, reason="slow examples: set EXO_HEAVY=1")
@pytest.mark.parametrize("page", [p for p in page_ids() if any(b.slow for b in blocks(ROOT / "docs" / p))])
def test_every_example_runs(page: str, tmp_path: Path) -> None:
    run_blocks(blocks(ROOT / "docs" / page), tmp_path)


def test_the_examples_are_found() -> None:
    """The extraction sees the fences (a page's example in a wrongly spelt fence is not tested)."""
    found = all_blocks()
    assert len(found) >= 10
    assert any(b.slow for b in found) and any(not b.slow for b in found)
    for b in found:
        assert b.code.strip(), f"docs/{b.page}:{b.line}: an empty bash block"
    for page in pages():
        text = page.read_text()
        for fence in ("```sh\n", "```shell\n", "```console\n"):
            assert fence not in text, f"{page}: use ```bash (tested) or ```text (not run), not {fence.strip()}"
