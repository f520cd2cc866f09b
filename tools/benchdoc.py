"""Shared by the benchmarks: put one ``## name`` section into docs/benchmarks.md."""

from __future__ import annotations

from pathlib import Path

DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"


def write_section(text: str) -> None:
    """Replace the section that ``text`` heads (its first line, ``## name``) up to the next
    ``## `` heading, or append it; the file is re-read just now, the other sections are kept."""
    heading = text.split("\n", 1)[0]
    if not heading.startswith("## "):
        raise ValueError(f"a benchmarks section starts with '## name', not {heading!r}")
    doc = DOC.read_text(encoding="utf-8") if DOC.exists() else "# Benchmarks\n"
    body = text.strip("\n") + "\n"
    start = doc.find(f"\n{heading}\n")
    if start < 0:
        doc = doc.rstrip("\n") + "\n\n" + body
    else:
        end = doc.find("\n## ", start + 1)
        doc = doc[:start + 1] + body + ("\n" + doc[end + 1:] if end >= 0 else "")
    DOC.parent.mkdir(parents=True, exist_ok=True)
    DOC.write_text(doc, encoding="utf-8")
