"""Control law (15) with the model parameters of ``[model]`` (and a moving setpoint's
feed-forward, :meth:`SlidingLaw.terms`):

``u = σ01 q2 + f(q1 + x1d, q3 + x2d) + m1 [−q1 − q2 + u∞ − λ s − β/N(s) sign(s)]``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ecp210.control import kernel
from ecp210.control.checks import require
from ecp210.control.model import Mechanics
from ecp210.control.reaching import ReachingLaw
from ecp210.settings import nonneg, positive, real


class LawTerms(NamedTuple):
    """The terms of (15) (N); ``u`` is their sum."""

    u_visc: float
    """σ01 q2: viscous friction of cart 1 compensated."""
    u_spring: float
    """f(q1 + x1d, q3 + x2d) of (12): the contact force compensated."""
    u_lin: float
    """m1 (−q1 − q2): the reduced dynamics (23)."""
    u_hinf: float
    """m1 u∞: the H∞ stage (42)."""
    u_lam: float
    """−m1 λ s."""
    u_disc: float
    """−m1 β/N(s) sign(s): the discontinuous term."""
    n_s: float
    """N(s) of (16)."""


class SlidingLaw:
    """Law (15); ``sliding=False`` drops the λ and discontinuous terms (the ``hinf`` baseline).
    The kernel :func:`ecp210.control.kernel.law_terms` on the parameters :meth:`fill` writes."""

    __slots__ = ("beta", "c", "k", "lam", "m1", "prm", "reach", "sigma01", "sliding")

    def __init__(self, model: Mechanics, *, beta: float, lam: float, delta0: float,
                 alpha: float, p: float, sliding: bool = True) -> None:
        require("beta", beta, positive(), "control law (15)")
        require("lam", lam, nonneg(), "control law (15)")
        require("m1", model.m1, real(0.0, lo_open=True), "control law (15)")
        self.reach = ReachingLaw(delta0=delta0, alpha=alpha, p=p)
        self.beta, self.lam, self.sliding = float(beta), float(lam), bool(sliding)
        self.m1, self.sigma01, self.k, self.c = model.m1, model.sigma01, model.k, model.c
        self.prm = self.fill(np.zeros(kernel.PARAMS))

    def fill(self, prm: np.ndarray) -> np.ndarray:
        """Write the law's entries of a controller parameter vector
        (:mod:`ecp210.control.kernel` layout) and return it."""
        r = self.reach
        prm[[kernel.LM1, kernel.SIGMA01, kernel.BETA, kernel.LAM, kernel.SLIDING, kernel.MK,
             kernel.MC]] = self.m1, self.sigma01, self.beta, self.lam, self.sliding, self.k, self.c
        prm[[kernel.DELTA0, kernel.ALPHA, kernel.POW, kernel.S_CUT, kernel.S_FLAT]] = (
            r.delta0, r.alpha, r.p, r.s_cut, r.s_flat)
        return prm

    def terms(self, x1: float, x2: float, q1: float, q2: float, s: float,
              uinf: float, v1d: float = 0.0, a1d: float = 0.0) -> LawTerms:
        """Each term of (15) for measured positions x1, x2 (m), q1, q2 of (8), s and u∞.

        A moving setpoint (velocity ``v1d``, acceleration ``a1d`` of x1d) adds its
        feed-forward: (15) cancels σ01 ẋ1 = σ01 (q2 + v1d) and imposes q̇2 = ẍ1 − a1d, so
        ``u_visc = σ01 (q2 + v1d)`` and ``u_lin = m1 (a1d − q1 − q2)`` (both 0 extra for a
        constant setpoint)."""
        return LawTerms(*kernel.law_terms(self.prm, x1, x2, q1, q2, s, uinf, v1d, a1d))
