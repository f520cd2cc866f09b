"""refsim: the benchmarks' reference workload -- a plain-Python simulation of one paper run.

    python tools/refsim.py [--duration 10] [--substep 1e-5]

The Table 1 plant (two carts, a spring with backlash c, viscous and Coulomb friction) under a
PD law on cart 2 (set point x2d = 2 cm, 1 kHz, 20 N saturation), integrated by a semi-implicit
Euler step every 10 µs with a stick/slip test on each cart: 1,000,000 substeps for 10 s. Only
the standard library (no numpy, no numba, no ecp210): its time is that of the interpreter on
this machine, which is what the whole-process benchmarks (``tools/bench_startup.py``) divide
by. Prints the final positions (a check that the work was done) and the wall time.
"""

from __future__ import annotations

import argparse
import sys
import time

M1, M2, C, S1, S2, FC1, FC2, K = 1.0, 0.6, 0.01, 10.0, 17.0, 0.1, 0.1, 375.0
KP, KD, X2D, UMAX = 60.0, 8.0, 0.02, 20.0


def simulate(
    duration: float = 10.0, substep: float = 1e-5, period: float = 1e-3
) -> tuple[float, float]:
    """Cart positions (m) after ``duration`` s; the law runs every ``period``, the plant every
    ``substep``."""
    x1 = v1 = x2 = v2 = 0.0
    inner = round(period / substep)
    h = substep
    for _ in range(round(duration / period)):
        u = KP * (X2D - x2) - KD * v2
        u = UMAX if u > UMAX else -UMAX if u < -UMAX else u
        for _ in range(inner):
            d = x1 - x2
            f = K * (d - C) if d > C else K * (d + C) if d < -C else 0.0
            a1 = u - f - S1 * v1
            if v1 == 0.0 and -FC1 <= a1 <= FC1:
                a1 = 0.0
            else:
                a1 -= FC1 if (v1 > 0.0 or (v1 == 0.0 and a1 > 0.0)) else -FC1
            a2 = f - S2 * v2
            if v2 == 0.0 and -FC2 <= a2 <= FC2:
                a2 = 0.0
            else:
                a2 -= FC2 if (v2 > 0.0 or (v2 == 0.0 and a2 > 0.0)) else -FC2
            n1 = v1 + h * a1 / M1
            n2 = v2 + h * a2 / M2
            v1 = 0.0 if v1 * n1 < 0.0 else n1  # a reversal through zero stops the cart
            v2 = 0.0 if v2 * n2 < 0.0 else n2
            x1 += h * v1
            x2 += h * v2
    return x1, x2



def wall_times(times: int = 3) -> list[float]:
    """Wall times (s) of ``times`` 10 s runs in this process: the reference the benchmarks
    divide by."""
    out = []
    for _ in range(times):
        w0 = time.perf_counter()
        simulate(10.0)
        out.append(time.perf_counter() - w0)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds")
    ap.add_argument("--substep", type=float, default=1e-5, help="integrator substep (s)")
    args = ap.parse_args()
    w0 = time.perf_counter()
    x1, x2 = simulate(args.duration, args.substep)
    print(f"x1 {1e3 * x1:.3f} mm, x2 {1e3 * x2:.3f} mm, {time.perf_counter() - w0:.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
