"""The compiler of the kernels: numba's ``njit`` in nopython mode, cached on disk.

Every kernel of :mod:`ecp210.sim`, :mod:`ecp210.control` and the sweep's loop (plant step,
observer, surface, reaching law, law, safety clip, sensors, the loop over scenarios) is a
plain typed function decorated with :data:`kernel`. The first call compiles it and writes the
machine code to numba's cache, in a folder of its own for this version of the kernels
(:func:`cache_dir`: ``__pycache__/kernels-<stamp>`` beside this file, under
``NUMBA_CACHE_DIR`` when set, e.g. for a read-only install; the stamp hashes the source of
every kernel module, this one's decorators included, and the numba and Python versions).
numba's own check of a cached kernel looks at its file alone: it would reuse machine code
that inlined a kernel of another file since changed, or that was compiled under other
decorator options (a stale ``nogil`` build cost a real-time run 1 % of its ticks here); a
folder per stamp rules both out. Later processes load the kernels in well under a second;
compiling all of them takes about half a minute of CPU.

``ECP210_JIT`` chooses how a process gets its kernels:

- ``compile`` (default): compiled (from the cache once it is there);
- ``auto``: compiled if the cache holds this version's kernels, else the same functions run
  as Python for this process while ``python -m ecp210.rig.lab.warm`` compiles them in the
  background, so the next process finds them cached;
- ``python``: uncompiled, as ``NUMBA_DISABLE_JIT=1``, and numba never imported.

``ecp210 run`` asks for ``python`` for a lockstep SIL run of at most 5 s (it answers sooner),
``auto`` for a longer one or a rig's, and ``compile`` in real time on the SIL plant, unless
``ECP210_JIT`` is set (``rig/cli/run.py``, ``kernel_mode``).

"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import importlib.util
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

MODULES = ("ecp210.jit", "ecp210.sim.wave", "ecp210.sim.moreau", "ecp210.sim.gap",
           "ecp210.sim.events", "ecp210.sim.exact", "ecp210.sim.sensors", "ecp210.sim.rig",
           "ecp210.control.kernel", "ecp210.drivers.base", "ecp210.rig.safety",
           "ecp210.rig.lab.kernel")
"""The modules that hold kernels (their sources stamp the cache folder)."""


@functools.cache
def _stamp() -> str:
    """A hash of the kernels' sources and of the numba and Python versions (numba's from its
    metadata: importing numba is what a process running uncompiled does without)."""
    h = hashlib.sha256(f"{importlib.metadata.version('numba')} {sys.version}".encode())
    for name in MODULES:
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.origin:
            h.update(Path(spec.origin).read_bytes())
    return h.hexdigest()[:16]


def cache_dir() -> Path:
    """The folder of this version's compiled kernels (see the module docstring)."""
    base = os.environ.get("NUMBA_CACHE_DIR")
    folder = Path(base) if base else Path(__file__).resolve().parent / "__pycache__"
    if not base and not os.access(folder.parent, os.W_OK):
        folder = Path.home() / ".cache" / "ecp210"
    return folder / f"kernels-{_stamp()}"


def marker() -> Path:
    """The file that says this version's kernels are all in :func:`cache_dir` (written by
    ``ecp210.rig.lab.warm``)."""
    return cache_dir() / "complete.ok"


def _choose() -> bool:
    """Whether this process compiles its kernels (see the module docstring); numba itself is
    imported only then (0.25 s here, and its target context 0.5 s more at the first kernel)."""
    mode = os.environ.get("ECP210_JIT", "compile")
    if mode == "python":
        return False
    if mode == "auto":
        try:
            done = marker()
        except OSError:
            done = None
        if done is not None and not done.exists():
            _compile_in_background(done)
            return False
    import numba

    return not numba.config.DISABLE_JIT


WARM = "ecp210.rig.lab.warm"
"""The module that compiles every kernel and writes the :func:`marker` (run as ``-m``)."""


def _compile_in_background(done: Path) -> None:
    """Start ``python -m ecp210.rig.lab.warm`` detached, unless one started in the last 10
    minutes."""
    lock = done.with_suffix(".lock")
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        if lock.exists() and time.time() - lock.stat().st_mtime < 600.0:
            return
        lock.write_text(str(os.getpid()), encoding="utf-8")
        subprocess.Popen([sys.executable, "-m", WARM], stdin=subprocess.DEVNULL,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True, env={**os.environ, "ECP210_JIT": "compile"})
    except OSError:  # no place to write: the next process compiles in the foreground
        return


COMPILED = _choose()
"""Whether the kernels of this process are compiled."""


def _plain(fn: Callable[..., Any]) -> Callable[..., Any]:
    return fn


if COMPILED:
    import numba

    numba.config.CACHE_DIR = str(cache_dir())  # read by each kernel's decorator below

kernel: Any = numba.njit(cache=True) if COMPILED else _plain
"""Compile a function once (nopython, cached). It keeps the GIL: a single run's tick calls
these kernels, and releasing the GIL there would hand it to the telemetry thread in the middle
of the tick (the clock takes the GIL back before each deadline so that the tick runs whole,
:mod:`ecp210.rig.rt`); with ``nogil`` a real-time paper run missed ~1 % of its ticks here, its
read p99 0.85 ms instead of 0.08 ms."""

parallel_kernel: Any = numba.njit(cache=True, nogil=True, parallel=True) if COMPILED else _plain
"""Compile a loop with :data:`prange` over independent scenarios (one thread a core); it
releases the GIL (a sweep's progress display and a cluster worker's threads run meanwhile)."""

prange: Any = numba.prange if COMPILED else range

__all__ = ["COMPILED", "cache_dir", "kernel", "larger", "marker", "parallel_kernel", "prange",
           "smaller"]


@kernel
def smaller(a: float, b: float) -> float:
    """``min(a, b)`` as Python's: ``a`` on ties and when either is NaN but ``b < a``."""
    return b if b < a else a


@kernel
def larger(a: float, b: float) -> float:
    """``max(a, b)`` as Python's: ``a`` on ties and when either is NaN but ``b > a``."""
    return b if b > a else a
