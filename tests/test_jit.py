"""How a process gets its kernels (ecp210/jit.py): compiled from the cache, or uncompiled
while the cache is cold under ``ECP210_JIT=auto`` (what ``ecp210 run`` uses)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

PROBE = ("import ecp210.jit as j, ecp210.sim.exact as e; "
         "print(j.COMPILED, j.marker(), type(e.advance).__name__)")


def probe(cache: Path, mode: str) -> list[str]:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "ECP210_JIT": mode}
    env.pop("NUMBA_DISABLE_JIT", None)
    run = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                         env=env, timeout=300)
    assert run.returncode == 0, run.stderr
    return run.stdout.split()


def test_auto_runs_uncompiled_while_the_cache_is_cold_and_compiled_once_marked(
        tmp_path: Path) -> None:
    compiled, marker, kind = probe(tmp_path, "compile")
    assert compiled == "True" and kind == "CPUDispatcher"
    lock = Path(marker).with_suffix(".lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    lock.write_text("0", encoding="utf-8")  # a compilation under way: none is started here
    compiled, _, kind = probe(tmp_path, "auto")
    assert compiled == "False" and kind == "function"  # the plain Python functions
    assert not Path(marker).exists()
    Path(marker).write_text("compiled\n", encoding="utf-8")
    compiled, _, kind = probe(tmp_path, "auto")
    assert compiled == "True" and kind == "CPUDispatcher"
    assert probe(tmp_path, "python")[0] == "False"
