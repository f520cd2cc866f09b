"""Exponential reaching law (16) and the sliding condition of (18)/(21)."""

from __future__ import annotations

import math
import sys
from typing import NamedTuple

from ecp210.control.checks import require
from ecp210.errors import DesignError
from ecp210.settings import nonneg, positive, real

_EXP_CUTOFF = 746.0
"""``exp(-x) == 0.0`` in double precision for every ``x >= 746``: beyond it N(s) is exactly δ0."""
_LN_MAX = math.log(sys.float_info.max)
"""``exp(x)`` of a larger ``x`` overflows a double."""
_EXP_FLAT = 2.0 ** -60
"""``exp(-x) == 1.0`` in double precision for every ``0 <= x <= 2**-60`` (``1 - x`` is far closer
to 1 than to the next double below, ``1 - 2**-53``): below it N(s) is exactly 1."""


def reaching_refusal(alpha: float, p: float) -> str | None:
    """Why (16) cannot be evaluated in double precision with these α and p, else None: its
    cut-off ``(746/α)^(1/p)`` (where the exponential reaches 0) must be a finite float, i.e.
    ``ln(746/α)/p < ln(max float)``."""
    ln = math.log(_EXP_CUTOFF / alpha)
    if ln > 0.0 and ln / p >= _LN_MAX:
        return (f"must be > {ln / _LN_MAX:.3g} with alpha = {alpha:g} (below it the cut-off "
                "(746/alpha)^(1/p) of (16) overflows a double)")
    return None


class ReachingLaw:
    """Reaching law (16): ``N(s) = δ0 + (1 - δ0) exp(-α |s|^p)``, ``0 < δ0 <= 1``, ``α, p > 0``.

    Safe for every float ``s``: ``α |s|^p`` is never formed once ``|s|`` passes the point where the
    exponential underflows to 0 (``|s| >= (746/α)^(1/p)``), so ``|s|`` up to ``inf`` gives δ0
    instead of an ``OverflowError``. ``δ0 = 1`` is the conventional reaching law (§3.2).
    Near the surface, ``|s| <= s_flat`` with ``α s_flat^p <= 2⁻⁶⁰``, the exponential is exactly
    1.0 in double precision, so N(s) is evaluated as ``δ0 + (1 - δ0) * 1.0`` -- the same value,
    without the power and the exponential (for the paper's α = p = 10: every ``|s| < 0.012``).
    """

    __slots__ = ("_n", "alpha", "delta0", "p", "s_cut", "s_flat")

    def __init__(self, *, delta0: float, alpha: float, p: float) -> None:
        require("delta0", delta0, real(0.0, 1.0, lo_open=True), "reaching law (16)")
        require("alpha", alpha, positive(), "reaching law (16)")
        require("p", p, positive(), "reaching law (16)")
        if why := reaching_refusal(alpha, p):
            raise DesignError(f"reaching law (16): p = {p!r}: {why}")
        self.delta0 = float(delta0)
        self.alpha = float(alpha)
        self.p = float(p)
        self.s_cut = (_EXP_CUTOFF / self.alpha) ** (1.0 / self.p)
        flat = (_EXP_FLAT / self.alpha) ** (1.0 / self.p)
        while flat > 0.0 and self.alpha * flat ** self.p > _EXP_FLAT:  # pow rounding
            flat *= 1.0 - 1e-12
        self.s_flat = flat
        from ecp210.control import kernel  # compiled: not for reaching_refusal, which a
        self._n = kernel.reaching  # configuration's check calls (numba is ~0.3 s to load)

    def __call__(self, s: float) -> float:
        """N(s) of (16), in ``[δ0, 1]``."""
        return self._n(s, self.delta0, self.alpha, self.p, self.s_flat, self.s_cut)


class SlidingCondition(NamedTuple):
    """The existence condition of sliding modes (18): ``β/N(s) > (Fc1 + M)/m1``.

    ``β/N(s)`` ranges over ``[β, β/δ0]`` (19); the condition holds for every s when it holds at
    the smallest value, ``β`` (N = 1, near the surface).
    """

    gain_min: float
    """β, the smallest β/N(s) (at s = 0), m/s²."""
    gain_max: float
    """β/δ0, the largest β/N(s) (|s| → ∞), m/s²."""
    bound: float
    """(Fc1 + M)/m1, what the discontinuous term must dominate, m/s²."""

    @property
    def holds(self) -> bool:
        """True when the condition holds for every s."""
        return self.gain_min > self.bound

    @property
    def margin(self) -> float:
        """β − (Fc1 + M)/m1; negative means sliding is not guaranteed near s = 0."""
        return self.gain_min - self.bound

    def describe(self) -> str:
        """One line for reports."""
        verdict = "holds" if self.holds else "VIOLATED"
        return (f"sliding condition (18): beta/N(s) in [{self.gain_min:.4g}, {self.gain_max:.4g}]"
                f" > (Fc1 + M)/m1 = {self.bound:.4g}: {verdict} (margin {self.margin:+.4g})")


def sliding_condition(*, beta: float, delta0: float, fc1: float, m1: float,
                      w1_bound: float) -> SlidingCondition:
    """Evaluate the sliding condition (18) for gains β, δ0, model Fc1, m1 and the bound M of (7)."""
    require("beta", beta, positive(), "sliding condition (18)")
    require("delta0", delta0, real(0.0, 1.0, lo_open=True), "sliding condition (18)")
    require("fc1", fc1, nonneg(), "sliding condition (18)")
    require("m1", m1, positive(), "sliding condition (18)")
    require("w1_bound", w1_bound, nonneg(), "sliding condition (18)")
    return SlidingCondition(beta, beta / delta0, (fc1 + w1_bound) / m1)
