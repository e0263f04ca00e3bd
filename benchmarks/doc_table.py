"""A table that a benchmark measures, written into a doc between its two marker lines, so that the
doc's figures are the last run's and cannot go stale by hand."""

from __future__ import annotations

from pathlib import Path


def write_marked(doc: Path, begin: str, end: str, lines: list[str]) -> None:
    """Replace doc's text from the marker `begin` through the marker `end` with lines (which start
    with begin and end with end, so that the next run finds them again)."""
    text = doc.read_text()
    start, stop = text.index(begin), text.index(end) + len(end)
    doc.write_text(text[:start] + "\n".join(lines) + text[stop:])
