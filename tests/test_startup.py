"""What a run's process loads and how it ends (issue 26 item 2): ``import ecp210`` stays light,
the ``ecp210 run`` command imports none of the heavy optional libraries, and the program
``ecp210 run`` ends with its exit handlers run and its output and log complete, without the
interpreter's teardown (its cost is in docs/benchmarks.md, ``## startup``; no test times it)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import ecp210

ROOT = Path(__file__).resolve().parents[1]
HEAVY = (
    "rerun",
    "scipy.linalg",
    "scipy.signal",
    "scipy.interpolate",
    "scipy.optimize",
    "scipy.io",
    "matplotlib",
    "polars",
    "pandas",
    "pyarrow",
    "cantools",
    "serial",
    "can",
)
"""Libraries a SIL lockstep run does not need (Rerun, design and analysis, plotting, real-rig
I/O); of scipy the parts ecp210 uses (``import numba`` loads the bare package itself)."""


def _python(code: str, **env: str) -> subprocess.CompletedProcess[str]:
    """``python -c code`` with this checkout first on the path (and ``env`` added)."""
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    return subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": path, **env},
        timeout=300,
        check=False,
    )


def _loaded(code: str, names: tuple[str, ...], **env: str) -> list[str]:
    """Which of the modules ``names`` are imported after ``code`` ran."""
    out = _python(
        f"{code}\nimport json, sys\nprint(json.dumps([n for n in {names!r} if n in sys.modules]))",
        **env,
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.splitlines()[-1])


def test_importing_ecp210_loads_no_library() -> None:
    light = (*HEAVY, "scipy", "numpy", "numba", "importlib.metadata")  # metadata: __version__
    assert _loaded("import ecp210", light) == []


def test_the_version_is_read_on_first_use() -> None:
    out = _python(
        "import sys, ecp210; v = ecp210.__version__; print(v, 'importlib.metadata' in sys.modules)"
    )
    assert out.stdout.split() == [ecp210.__version__, "True"], out.stderr


def test_a_lockstep_run_imports_no_heavy_library(tmp_path: Path) -> None:
    """The command's import path (uncompiled kernels: with compiled ones, numba's own start-up
    imports scipy for its BLAS check, which is numba's business, not ours)."""
    log = tmp_path / "run.mcap"
    code = (
        "from ecp210.rig.cli.main import main\n"
        f"assert main(['run', '--config', 'paper', '--duration', '0.05', '--out', "
        f"{str(log)!r}, '--force', '-q']) == 0"
    )
    assert _loaded(code, HEAVY, ECP210_JIT="python") == []
    assert log.exists()


def test_the_program_ends_with_its_exit_handlers_run_and_no_teardown(tmp_path: Path) -> None:
    """``python -m ecp210 run`` as a lab starts it: the exit handlers registered before it ran
    (coverage's, a caller's) run and print after the summary, the log is complete, the exit
    status is the run's -- and the interpreter's teardown (which would collect ``tell`` and
    print 'torn down') is skipped."""
    log = tmp_path / "run.mcap"
    code = (
        "import atexit, os, runpy, sys\n"
        "class Tell:\n"
        "    def __del__(self, write=os.write):\n"
        "        write(1, b'torn down\\n')\n"
        "tell = Tell()\n"
        "atexit.register(print, 'exit handler ran')\n"
        f"sys.argv = ['ecp210', 'run', '--config', 'paper', '--duration', '0.05', '--out', "
        f"{str(log)!r}, '--force']\n"
        "runpy.run_module('ecp210', run_name='__main__')\n"
    )
    out = _python(code, ECP210_JIT="python")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].startswith("completed: 50 ticks"), out.stdout
    assert lines[-2:] == [f"log: {log}", "exit handler ran"], out.stdout
    assert "torn down" not in out.stdout
    assert len(ecp210.read_log(log).ticks["seq"]) == 50


def test_a_failed_run_ends_with_its_exit_status(tmp_path: Path) -> None:
    out = _python(
        "import runpy, sys\n"
        "sys.argv = ['ecp210', 'run', '--config', 'no-such-config']\n"
        "runpy.run_module('ecp210', run_name='__main__')\n",
        ECP210_JIT="python",
    )
    assert out.returncode == 2, out.stderr
    assert out.stderr.startswith("ecp210: config error:"), out.stderr
