"""Rewrite one generated section of the README, between ``<!-- NAME:begin -->`` and
``<!-- NAME:end -->``; shared by the scripts that build the README's tables."""

from __future__ import annotations

import re
import sys
from pathlib import Path


def update_section(readme: Path, name: str, content: str) -> int:
    """Returns 0, or 2 (with a message) when the README has no such markers."""
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    text = readme.read_text()
    if begin not in text or end not in text:
        print(f"{readme}: no {begin} ... {end} markers", file=sys.stderr)
        return 2
    pattern = re.compile(re.escape(begin) + ".*?" + re.escape(end), re.S)
    readme.write_text(pattern.sub(lambda _: f"{begin}\n{content}\n{end}", text))
    return 0
