"""Encoder and actuator models of the simulated rig (counts exist only here and in drivers)."""

from __future__ import annotations

import math
import random
from typing import Any

import numpy as np

from ecp210.jit import kernel
from ecp210.sim.settings import ActuatorSettings, EncoderSettings


class Encoder:
    """Quadrature encoders of both carts: optional seeded Gaussian noise (m), then quantisation.

    Counts are rounded to the nearest integer (ties away from zero), so the quantisation error
    is at most half a count.
    """

    def __init__(self, settings: EncoderSettings) -> None:
        self.settings = settings
        self.counts_per_m1 = settings.counts_per_m1
        self.counts_per_m2 = settings.counts_per_m2
        self._noise = settings.noise
        self._rng = random.Random(settings.seed)
        sense(0.0, 0.0, 1.0, 1.0, 0.0, 0.0)  # the kernel loaded now, not by the first sample

    def reset(self) -> None:
        """Restart the noise sequence from the seed."""
        self._rng = random.Random(self.settings.seed)

    def counts(self, x1: float, x2: float) -> tuple[int, int]:
        """Encoder counts of positions ``x1``, ``x2`` (m)."""
        n1 = n2 = 0.0
        if self._noise > 0.0:
            g = self._rng.gauss
            n1 = g(0.0, self._noise)
            n2 = g(0.0, self._noise)
        if not (math.isfinite((x1 + n1) * self.counts_per_m1)
                and math.isfinite((x2 + n2) * self.counts_per_m2)):
            raise ValueError(f"encoder: position x1 = {x1 + n1!r} or x2 = {x2 + n2!r} m is "
                             "not finite")
        c1, c2 = sense(x1, x2, self.counts_per_m1, self.counts_per_m2, n1, n2)
        return int(c1), int(c2)


@kernel
def nearest(c: float) -> float:
    """``c`` rounded to the nearest integer, ties away from zero (a finite ``c``)."""
    n = math.floor(abs(c) + 0.5)
    return n if c >= 0.0 else -n


@kernel
def sense(x1: float, x2: float, cpm1: float, cpm2: float, n1: float, n2: float
          ) -> tuple[float, float]:
    """Encoder counts of positions ``x1``, ``x2`` (m) read with the noise ``n1``, ``n2`` (m),
    rounded to the nearest count (ties away from zero); finite positions."""
    return nearest((x1 + n1) * cpm1), nearest((x2 + n2) * cpm2)


@kernel
def actuate(u: float, lim: float, q: float, top: float) -> float:
    """Force (N) applied for the command ``u`` (N): 0 N if not finite, saturation at ``±lim``,
    then the nearest of the DAC levels ``n q``, ``|n| <= top`` (none when ``q = 0``)."""
    if not math.isfinite(u):
        return 0.0
    u = lim if u > lim else (-lim if u < -lim else u)
    if q > 0.0:
        n = nearest(u / q)
        return (top if n > top else (-top if n < -top else n)) * q
    return u


class Actuator:
    """Servo amplifier and DAC: saturation at ``±force_limit``, then DAC quantisation.

    A non-finite command gives 0 N (zero force on any doubt). With quantisation the output is
    the nearest DAC level within the limit.
    """

    def __init__(self, settings: ActuatorSettings) -> None:
        self.settings = settings
        self.limit = settings.force_limit
        """Saturation of the force (N)."""
        self.quantum = settings.newtons_per_count
        """The DAC's step (N; 0: none)."""
        self.max_counts = (math.floor(settings.force_limit / self.quantum * (1.0 + 1e-12))
                           if self.quantum > 0.0 else 0)
        """The largest DAC level within the limit (counts)."""
        actuate(0.0, self.limit, self.quantum, float(self.max_counts))  # loaded now

    def force(self, u: Any) -> float:
        """Force (N) actually applied for the command ``u`` (N)."""
        try:
            if not math.isfinite(u):
                return 0.0
        except TypeError:
            return 0.0
        return actuate(float(u), self.limit, self.quantum, float(self.max_counts))


@kernel
def delayed(ring: np.ndarray, n: int, f: float) -> float:
    """The force felt at plant step ``n`` under a transport delay of ``d = len(ring)`` steps:
    the one written at step ``n − d`` (0 N for ``n < d``; ``ring`` zeros at step 0), ``f`` of
    step ``n`` stored in its place. An empty ring: no delay, ``f``."""
    d = len(ring)
    if d == 0:
        return f
    i = n % d
    out = ring[i]
    ring[i] = f
    return out


class Delay:
    """The actuation delay of ``[plant] delay`` s on a plant stepped by ``quantum`` s: the
    nearest whole number of steps (:attr:`steps`), a ring of that many forces
    (:func:`delayed`); 0 steps: the force passes unchanged."""

    def __init__(self, delay: float, quantum: float) -> None:
        self.steps = int(nearest(delay / quantum))
        self.ring = np.zeros(self.steps)
        """The forces of the last :attr:`steps` steps."""
        self.n = 0
        """Plant steps so far (where the ring stands)."""
        delayed(np.zeros(1), 0, 0.0)  # the kernel loaded now, not by the first step

    def __call__(self, f: float) -> float:
        """The force (N) the plant feels during this step, for ``f`` written now."""
        if not self.steps:
            return f
        out = delayed(self.ring, self.n, f)
        self.n += 1
        return out
