"""The adversary set of issue 23 (``tools/adversary.py``: config fuzz, damaged logs, signals,
the control socket) replayed whole: every case refused by name, none a traceback, none
silent, nothing lost. The tool itself once broke at its socket cases without any test seeing
it (its ``--help`` still worked)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

TOOL = Path(__file__).resolve().parents[1] / "tools" / "adversary.py"


@pytest.mark.slow  # ~30 s of processes, signals and sockets
def test_the_adversary_set_finds_no_traceback_no_silence_and_no_loss() -> None:
    run = subprocess.run([sys.executable, str(TOOL), "--budget", "600"], capture_output=True,
                         text=True, timeout=900)
    last = run.stdout.strip().splitlines()[-1] if run.stdout.strip() else run.stderr
    m = re.fullmatch(r"cases (\d+) / tracebacks 0 / silent 0 / lost 0", last)
    assert run.returncode == 0 and m, run.stdout[-3000:] + run.stderr[-3000:]
    assert int(m.group(1)) >= 100  # the whole set ran, socket cases included
    assert "socket: " not in run.stdout  # no socket case failed (a failure names its case)
