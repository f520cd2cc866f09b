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


RUN = ("import atexit, os, sys\n"
       "def report():\n"
       "    import ecp210.jit as j\n"
       "    print(j.COMPILED, j.marker().exists(), 'numba' in sys.modules,"
       " os.environ.get('ECP210_JIT'))\n"
       "atexit.register(report)\n"
       "from ecp210.rig.cli.main import main\n"
       "sys.argv = ['ecp210', 'run', '--out', '', '-q', *sys.argv[1:]]\n"
       "main()\n")
"""``ecp210 run`` itself (``main()`` on the process's argv, ending the process), then what
its kernels were."""


def run_mode(*args: str, mode: str | None = None) -> list[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("ECP210_JIT", "NUMBA_DISABLE_JIT")}
    if mode is not None:
        env["ECP210_JIT"] = mode
    run = subprocess.run([sys.executable, "-c", RUN, *args], capture_output=True, text=True,
                         env=env, timeout=300)
    return [str(run.returncode), *run.stdout.split()]


def test_a_short_lockstep_run_is_uncompiled_and_never_loads_numba() -> None:
    code, compiled, _, numba, left = run_mode("--duration", "0.1")
    assert (code, compiled, numba, left) == ("0", "False", "False", "None")


def test_an_in_process_run_leaves_the_callers_kernels_as_its_environment_says() -> None:
    """A caller's ``main(["run", ...])`` (a notebook's) asks nothing: its later sweeps still
    compile."""
    env = {k: v for k, v in os.environ.items() if k not in ("ECP210_JIT", "NUMBA_DISABLE_JIT")}
    probe = ("from ecp210.rig.cli.main import main\n"
             "code = main(['run', '--duration', '0.1', '--out', '', '-q'])\n"
             "import ecp210.jit as j\nprint(code, j.COMPILED)")
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         env=env, timeout=300)
    assert run.stdout.split() == ["0", "True"], run.stderr


def test_a_long_lockstep_run_is_compiled_once_cached_and_a_realtime_one_always() -> None:
    code, compiled, cached, numba, left = run_mode("--duration", "5.5")
    assert (code, compiled, left) == ("0", cached, "None")  # ECP210_JIT=auto
    _, compiled, _, numba, left = run_mode("--duration", "0.2", "--realtime")  # it may fault
    assert (compiled, numba, left) == ("True", "True", "None")  # on a stall: not the point


def test_ecp210_jit_in_the_environment_is_kept() -> None:
    code, compiled, _, numba, left = run_mode("--duration", "0.1", mode="compile")
    assert (code, compiled, numba, left) == ("0", "True", "True", "compile")


def test_a_run_uncompiled_and_compiled_logs_the_same_ticks(tmp_path: Path) -> None:
    """The same ticks whichever way ``ecp210 run`` chose (a push at 0.3 s: the plant's
    events)."""
    import numpy as np

    import ecp210

    config = tmp_path / "push.toml"
    config.write_text('[plant.w2]\nkind = "pulse"\namplitude = 3.75\nt0 = 0.3\n'
                      'duration = 0.05\n', encoding="utf-8")
    logs = []
    for mode in ("python", "compile"):
        out = tmp_path / f"{mode}.mcap"
        env = {**os.environ, "ECP210_JIT": mode}
        run = subprocess.run([sys.executable, "-m", "ecp210", "run", "--config", str(config),
                              "--duration", "0.6", "--out", str(out), "-q"],
                             capture_output=True, text=True, env=env, timeout=300)
        assert run.returncode == 0, run.stderr
        logs.append(ecp210.read_log(out))
    timing = {f for f in logs[0].fields if f.endswith("_us")}
    assert logs[0].fields == logs[1].fields and len(logs[0]) == 600
    for name in set(logs[0].fields) - timing:
        np.testing.assert_array_equal(logs[0].ticks[name], logs[1].ticks[name], err_msg=name)
