"""The shell examples of the documentation: every ```bash block of docs/**/*.md, in page order.
A block whose first line is ``# slow`` is slow (more than about 20 s)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
FENCE = re.compile(r"^```bash[ \t]*\n(.*?)^```[ \t]*$", re.S | re.M)


@dataclass(frozen=True)
class Block:
    page: str  #: relative to docs/
    index: int  #: 0-based, in the page
    line: int  #: 1-based line of the fence
    code: str

    @property
    def slow(self) -> bool:
        first = self.code.lstrip().splitlines()[0].strip() if self.code.strip() else ""
        return first == "# slow"


def pages() -> list[Path]:
    return sorted(p for p in DOCS.rglob("*.md") if "hooks" not in p.relative_to(DOCS).parts)


def blocks(page: Path) -> list[Block]:
    text = page.read_text()
    rel = page.relative_to(DOCS).as_posix()
    return [Block(rel, i, text.count("\n", 0, m.start()) + 1, m.group(1)) for i, m in enumerate(FENCE.finditer(text))]


def all_blocks() -> list[Block]:
    return [b for p in pages() for b in blocks(p)]
