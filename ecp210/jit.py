"""The compiler of the kernels: numba's ``njit`` in nopython mode, cached on disk.

Every kernel of :mod:`ecp210.sim` and :mod:`ecp210.control` (plant step, observer, surface,
reaching law, law, safety clip, the sweep's loop) is a plain typed function decorated with
:data:`kernel`. The first call compiles it (seconds) and writes the machine code to numba's
cache (``__pycache__`` next to the source, or ``NUMBA_CACHE_DIR`` when set, e.g. for a
read-only install); later processes load it from there. ``NUMBA_DISABLE_JIT=1`` runs the very
same functions as Python (debugging, coverage).
"""

from __future__ import annotations

from typing import Any

from numba import njit, prange

kernel: Any = njit(cache=True, nogil=True)
"""Compile a function once (nopython, cached, releases the GIL)."""

parallel_kernel: Any = njit(cache=True, nogil=True, parallel=True)
"""Compile a loop with :data:`prange` over independent scenarios (one thread a core)."""

__all__ = ["kernel", "larger", "parallel_kernel", "prange", "smaller"]


@kernel
def smaller(a: float, b: float) -> float:
    """``min(a, b)`` as Python's: ``a`` on ties and when either is NaN but ``b < a``."""
    return b if b < a else a


@kernel
def larger(a: float, b: float) -> float:
    """``max(a, b)`` as Python's: ``a`` on ties and when either is NaN but ``b > a``."""
    return b if b > a else a
