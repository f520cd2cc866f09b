"""Integral sliding surface (14): ``s = q1 + q2 + ∫ q1 dt − ∫ u∞ dt``."""

from __future__ import annotations

import numpy as np

from ecp210.control import kernel
from ecp210.control.checks import require
from ecp210.settings import choice

S0_MODES = ("paper-literal", "zero")


class SlidingSurface:
    """Surface (14) with its two integrals as state, integrated by explicit Euler per tick.

    ``s0 = "paper-literal"``: §6 states s(0) = 0, which cannot hold with both integrals at 0 for a
    step from rest (q1(0) = −x1d ≠ 0, design.md #6); we read it as the ∫q1 state starting at
    ``−(q1(0) + q2(0))`` so that s(0) = 0 exactly and the loop starts on the surface.
    ``s0 = "zero"``: both integrals start at 0, so s(0) = q1(0) + q2(0) and a reaching phase
    (16)/(22) comes first. The sliding dynamics (23) are the same; only the transient differs.
    """

    __slots__ = ("s0", "st")

    def __init__(self, *, s0: str = "paper-literal") -> None:
        require("s0", s0, choice(*S0_MODES), "surface (14)")
        self.s0 = s0
        self.st = np.zeros(kernel.STATE)
        """State (its integrals at :data:`ecp210.control.kernel.IQ1`, ``IUINF``)."""

    i_q1 = property(lambda self: float(self.st[kernel.IQ1]), doc="∫q1 dt")
    i_uinf = property(lambda self: float(self.st[kernel.IUINF]), doc="∫u∞ dt")

    def reset(self, q1: float, q2: float) -> None:
        """Start the integrals at the activation instant, per ``s0``."""
        kernel.surface_reset(self.st, self.s0 == "paper-literal", q1, q2)

    def value(self, q1: float, q2: float) -> float:
        """s of (14) for the current q1, q2 and integrals."""
        return kernel.surface_value(self.st, q1, q2)

    def advance(self, q1: float, uinf: float, h: float) -> None:
        """Both integrals over ``h`` seconds (explicit Euler: this tick's values held)."""
        kernel.surface_advance(self.st, q1, uinf, h)
