"""How a process gets its kernels (ecp210/jit.py): compiled from the cache, or uncompiled
while the cache is cold under ``ECP210_JIT=auto``; what ``ecp210 run`` asks for (uncompiled
for a short lockstep run, ``auto`` for a longer one, compiled in real time)."""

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


RUN = ("import os, sys\nfrom ecp210.rig.cli.main import main\n"
       "code = main(['run', '--out', '', '-q', *sys.argv[1:]])\n"
       "import ecp210.jit as j\n"
       "print(code, j.COMPILED, j.marker().exists(), 'numba' in sys.modules,"
       " os.environ.get('ECP210_JIT'))")


def run_mode(*args: str, mode: str | None = None) -> list[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("ECP210_JIT", "NUMBA_DISABLE_JIT")}
    if mode is not None:
        env["ECP210_JIT"] = mode
    run = subprocess.run([sys.executable, "-c", RUN, *args], capture_output=True, text=True,
                         env=env, timeout=300)
    assert run.returncode == 0, run.stderr
    return run.stdout.split()


def test_a_short_lockstep_run_is_uncompiled_and_never_loads_numba() -> None:
    code, compiled, _, numba, left = run_mode("--duration", "0.1")
    assert (code, compiled, numba, left) == ("0", "False", "False", "None")


def test_a_long_lockstep_run_is_compiled_once_cached_and_a_realtime_one_always() -> None:
    code, compiled, cached, numba, left = run_mode("--duration", "6")
    assert (code, compiled, left) == ("0", cached, "None")  # ECP210_JIT=auto
    code, compiled, _, numba, left = run_mode("--duration", "0.2", "--realtime")
    assert (code, compiled, numba, left) == ("0", "True", "True", "None")


def test_ecp210_jit_in_the_environment_is_kept() -> None:
    code, compiled, _, numba, left = run_mode("--duration", "0.1", mode="compile")
    assert (code, compiled, numba, left) == ("0", "True", "True", "compile")
