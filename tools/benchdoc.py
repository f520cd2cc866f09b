"""Shared by the benchmarks: put one ``## name`` section into docs/benchmarks.md (written, or
the printout of a block); the environment of a child process they time."""

from __future__ import annotations

import contextlib
import io
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TextIO

DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"


def child_env(root: Path) -> dict[str, str]:
    """The environment of a child process running checkout ``root`` as a lab would (bytecode
    written, the kernels compiled unless the command chooses otherwise)."""
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("PYTHONDONTWRITEBYTECODE", "ECP210_JIT", "NUMBA_DISABLE_JIT")
    }
    env["PYTHONPATH"] = str(root)
    return env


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


def publish(text: str, write: bool = True) -> None:
    """Print a benchmark's section ``text`` and, with ``write``, put it into the file
    (:func:`write_section`)."""
    print(text)
    if write:
        write_section(text)


class _Tee(io.TextIOBase):
    def __init__(self, *streams: TextIO) -> None:
        self.streams = streams

    def write(self, s: str) -> int:
        for st in self.streams:
            st.write(s)
        return len(s)

    def flush(self) -> None:
        for st in self.streams:
            st.flush()


@contextlib.contextmanager
def printed_section(name: str, write: bool = True) -> Iterator[None]:
    """Everything the block prints also becomes the ``## name`` section: the command that made
    it, then the output verbatim (for benchmarks whose report is their printout)."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(_Tee(sys.stdout, buf)):
        yield
    if write:
        cmd = " ".join(["python", *sys.argv])
        write_section(f"## {name}\n\n`{cmd}` ({time.strftime('%Y-%m-%d')}):\n\n```text\n"
                      f"{buf.getvalue().rstrip()}\n```")
