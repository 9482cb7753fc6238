"""Rewrite one generated section of a page (the README, docs/), between
``<!-- NAME:begin -->`` and ``<!-- NAME:end -->``; shared by the scripts that build the
generated tables."""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path


def script_main(doc: str, section: str, build, after_update=None) -> int:
    """A README-table script: print what ``build()`` makes; with ``--update README.md`` also
    rewrite the ``section`` markers (and run ``after_update``, e.g. to redraw a figure)."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--update", type=Path, help=f"page whose {section} section to rewrite")
    args = parser.parse_args()
    text = build()
    print(text)
    if not args.update:
        return 0
    if after_update is not None:
        after_update()
    return update_section(args.update, section, text)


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
