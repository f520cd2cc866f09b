"""Every script in tools/ starts: its imports resolve against the package as it is now (a
benchmark that no longer imports is found here, not when someone needs its figures)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

TOOLS = Path(__file__).resolve().parents[1] / "tools"
SCRIPTS = sorted(p.name for p in TOOLS.glob("*.py") if p.name != "benchdoc.py")


def test_there_are_tools() -> None:
    assert "bench_loop.py" in SCRIPTS and "stall.py" in SCRIPTS


HELP = """
import contextlib, io, json, runpy, sys, traceback
out = {}
for script in sys.argv[1:]:
    sys.argv = [script, "--help"]
    text = io.StringIO()
    try:
        with contextlib.redirect_stdout(text):
            runpy.run_path(script, run_name="__main__")
        code = 0
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else 1
    except BaseException:
        code, text = 1, io.StringIO(traceback.format_exc())
    out[script.rsplit("/", 1)[-1]] = (code, text.getvalue())
print(json.dumps(out))
"""
"""Runs each script's ``--help`` as ``__main__`` in one process (the imports they share are
paid once; a process per script took ~10 s here)."""


def test_every_tool_starts_and_explains_itself() -> None:
    paths = [str(TOOLS / s) for s in SCRIPTS]
    run = subprocess.run([sys.executable, "-c", HELP, *paths], cwd=TOOLS, capture_output=True,
                         text=True, timeout=300, env={**os.environ, "PYTHONPATH": str(TOOLS)})
    assert run.returncode == 0, run.stderr
    got = json.loads(run.stdout.splitlines()[-1])
    assert sorted(got) == SCRIPTS
    bad = {name: text for name, (code, text) in got.items() if code != 0 or "usage:" not in text}
    assert not bad, bad
