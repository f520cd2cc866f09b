"""Control law (15) with the model parameters of ``[model]`` (and a moving setpoint's
feed-forward, :meth:`SlidingLaw.terms`):

``u = σ01 q2 + f(q1 + x1d, q3 + x2d) + m1 [−q1 − q2 + u∞ − λ s − β/N(s) sign(s)]``.
"""

from __future__ import annotations

from typing import NamedTuple

from ecp210.control.checks import require
from ecp210.control.model import Mechanics, contact_force, sign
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
    """Law (15); ``sliding=False`` drops the λ and discontinuous terms (the ``hinf`` baseline)."""

    __slots__ = ("beta", "c", "k", "lam", "m1", "reach", "sigma01", "sliding")

    def __init__(self, model: Mechanics, *, beta: float, lam: float, delta0: float,
                 alpha: float, p: float, sliding: bool = True) -> None:
        require("beta", beta, positive(), "control law (15)")
        require("lam", lam, nonneg(), "control law (15)")
        require("m1", model.m1, real(0.0, lo_open=True), "control law (15)")
        self.reach = ReachingLaw(delta0=delta0, alpha=alpha, p=p)
        self.beta, self.lam, self.sliding = float(beta), float(lam), bool(sliding)
        self.m1, self.sigma01, self.k, self.c = model.m1, model.sigma01, model.k, model.c

    def terms(self, x1: float, x2: float, q1: float, q2: float, s: float,
              uinf: float, v1d: float = 0.0, a1d: float = 0.0) -> LawTerms:
        """Each term of (15) for measured positions x1, x2 (m), q1, q2 of (8), s and u∞.

        A moving setpoint (velocity ``v1d``, acceleration ``a1d`` of x1d) adds its
        feed-forward: (15) cancels σ01 ẋ1 = σ01 (q2 + v1d) and imposes q̇2 = ẍ1 − a1d, so
        ``u_visc = σ01 (q2 + v1d)`` and ``u_lin = m1 (a1d − q1 − q2)`` (both 0 extra for a
        constant setpoint)."""
        m1 = self.m1
        n_s = self.reach(s)
        if self.sliding:
            u_lam = -m1 * self.lam * s
            u_disc = -m1 * self.beta / n_s * sign(s)
        else:
            u_lam = u_disc = 0.0
        return LawTerms(self.sigma01 * (q2 + v1d), contact_force(x1, x2, self.k, self.c),
                        m1 * (a1d - (q1 + q2)), m1 * uinf, u_lam, u_disc, n_s)
