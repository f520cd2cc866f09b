"""Matrix exponential of the (small, stacked) mode generators of :mod:`ecp210.sim.exact`.

Taylor series with scaling and squaring, in numpy matmuls. ``scipy.linalg.expm`` is not used
on purpose: its Padé step runs through SciPy's multi-threaded OpenBLAS, and on a loaded 2-core
machine each 11 × 11 call then waits for its worker threads (measured 4–12 ms per call at
load ~3, against 0.02 ms with one thread) — long enough to trip the rig's 10 ms watchdog the
first time the carts move in a real-time SIL run. numpy's matmul on these sizes never threads.
"""

from __future__ import annotations

import math

import numpy as np

DEGREE = 14
"""Taylor degree after scaling to ``‖A‖₁ <= SCALED``: remainder ``<= 0.5^15 / 15! < 3e-17``."""
SCALED = 0.5


def expm(a: np.ndarray) -> np.ndarray:
    """``exp(A)`` of one matrix or a stack ``(..., n, n)`` (one scaling for the whole stack)."""
    a = np.asarray(a, dtype=float)
    norm = float(np.abs(a).sum(axis=-2).max(initial=0.0))
    if not math.isfinite(norm):
        raise ValueError(f"matrix exponential: non-finite generator (norm {norm!r})")
    s = max(0, math.ceil(math.log2(norm / SCALED))) if norm > SCALED else 0
    b = a / 2.0 ** s
    eye = np.eye(a.shape[-1])
    e = eye + b / DEGREE
    for j in range(DEGREE - 1, 0, -1):
        e = eye + (b @ e) / j
    for _ in range(s):
        e = e @ e
    return e
