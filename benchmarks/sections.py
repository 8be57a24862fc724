"""Sections of a generated doc between two marker lines, replaced by the benchmark that writes them."""

from __future__ import annotations

import re
from pathlib import Path


def splice_marked(doc: Path, lines: list[str], begin: str, end: str) -> None:
    """Put ``lines`` (which start with ``begin`` and end with ``end``) into ``doc``: in place of the block
    between the markers, or at the end of the file when it has none."""
    text = doc.read_text(encoding="utf-8") if doc.exists() else ""
    block = "\n".join(lines)
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    text = pattern.sub(lambda _m: block, text) if pattern.search(text) else text.rstrip("\n") + "\n\n" + block + "\n"
    doc.write_text(text, encoding="utf-8")
