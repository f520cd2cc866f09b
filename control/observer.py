"""Finite-time velocity observer (44) (Orlov et al. 2011) and its design conditions (47).

Discretisation ``"explicit"`` (default, faithful): forward Euler at the control period, as a
1 kHz fixed-step Simulink model with ode1 would run it:
``q̂(t_k) = q̂(t_{k-1}) + T · (44)(q̂(t_{k-1}), y(t_{k-1}), u(t_{k-1}))``, with T the time
elapsed since the previous tick (the period; more after a skipped tick).
Explicit Euler cannot stay on the sliding set of (45): once converged the estimates chatter in a
band of the order ``2 k3 T`` in q̂2 and ``2 k7 T`` in q̂4 (measured 2.0e-3 m/s for the paper's
gains at 1 kHz, with the plant at rest; tests/test_observer.py).

Discretisation ``"implicit"`` (our option, not the paper's): the injection terms of (44) are
taken at the new instant with the new measurement (backward Euler, the set-valued ``Sign``
solved exactly as in Brogliato, Polyakov & Efimov's implicit super-twisting), the model drift
explicitly. Each pair (q̂1, q̂2) / (q̂3, q̂4) is one scalar equation solved in closed form; the
numerical chattering vanishes (the error is exactly 0 at rest).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from ecp210.control.checks import require
from ecp210.control.model import Mechanics, contact_force, sign
from ecp210.control.settings import ObserverSettings
from ecp210.errors import DesignError
from ecp210.settings import choice, real

DISCRETISATIONS = ("explicit", "implicit")


class ObserverConditions(NamedTuple):
    """Conditions (47): ``Ψ1 < min{k1/2, k1 k3/(1 + k1)}``, ``Ψ2 < min{k5/2, k5 k7/(1 + k5)}``."""

    bound1: float
    """Largest admissible Ψ1 (exclusive), m/s²."""
    bound2: float
    """Largest admissible Ψ2 (exclusive), m/s²."""
    psi1: float
    """Configured Ψ1 (0: not checked)."""
    psi2: float
    """Configured Ψ2 (0: not checked)."""

    def describe(self) -> str:
        """One line for reports."""
        return ("observer conditions (47): " + _condition(1, self.psi1, self.bound1) + "; "
                + _condition(2, self.psi2, self.bound2))


def _condition(j: int, psi: float, bound: float) -> str:
    if psi <= 0.0:
        return f"Psi{j} < {bound:.4g} (Psi{j} not configured)"
    return f"Psi{j} = {psi:.4g} < {bound:.4g}: holds"


def observer_conditions(settings: ObserverSettings) -> ObserverConditions:
    """Evaluate (47) for the gains; a configured Ψj (> 0) that violates it raises DesignError."""
    o = settings
    b1 = min(o.k1 / 2.0, o.k1 * o.k3 / (1.0 + o.k1))
    b2 = min(o.k5 / 2.0, o.k5 * o.k7 / (1.0 + o.k5))
    if o.psi1 > 0.0 and not o.psi1 < b1:
        raise DesignError(f"observer condition (47) violated: Psi1 = {o.psi1:g} must be < "
                          f"min{{k1/2, k1 k3/(1 + k1)}} = {b1:g}")
    if o.psi2 > 0.0 and not o.psi2 < b2:
        raise DesignError(f"observer condition (47) violated: Psi2 = {o.psi2:g} must be < "
                          f"min{{k5/2, k5 k7/(1 + k5)}} = {b2:g}")
    return ObserverConditions(b1, b2, o.psi1, o.psi2)


class Observer:
    """Observer (44) in the error coordinates (8), driven by the measured q1, q3 and the command.

    ``start = "zero"``: q̂(0) = 0 as §6 states (the model then believes the carts sit at the
    setpoint); ``"measured"``: q̂1, q̂3 start at the measured positions, q̂2 = q̂4 = 0.
    """

    __slots__ = ("a1", "a2", "b1", "b2", "c", "conditions", "implicit", "k", "k1", "k2",
                 "k3", "k4", "k5", "k6", "k7", "k8", "q1", "q2", "q3", "q4", "start", "v1d",
                 "v2d", "x1d", "x2d", "y1", "y3")

    def __init__(self, model: Mechanics, settings: ObserverSettings, *, x1d: float,
                 x2d: float) -> None:
        require("x1d", x1d, real(), "observer (44)")
        require("x2d", x2d, real(), "observer (44)")
        require("start", settings.start, choice("zero", "measured"), "observer (44)")
        require("discretisation", settings.discretisation, choice(*DISCRETISATIONS),
                "observer (44)")
        self.conditions = observer_conditions(settings)
        o = settings
        self.k1, self.k2, self.k3, self.k4 = o.k1, o.k2, o.k3, o.k4
        self.k5, self.k6, self.k7, self.k8 = o.k5, o.k6, o.k7, o.k8
        self.start = o.start
        self.implicit = o.discretisation == "implicit"
        self.x1d, self.x2d = float(x1d), float(x2d)
        self.v1d = self.v2d = 0.0
        self.k, self.c = model.k, model.c
        self.a1, self.b1 = model.sigma01 / model.m1, 1.0 / model.m1
        self.a2, self.b2 = model.sigma02 / model.m2, 1.0 / model.m2
        self.q1 = self.q2 = self.q3 = self.q4 = 0.0
        self.y1 = self.y3 = 0.0

    def reset(self, q1: float, q3: float) -> None:
        """Initial estimate per ``start`` for the first measured q1, q3."""
        measured = self.start == "measured"
        self.q1 = q1 if measured else 0.0
        self.q3 = q3 if measured else 0.0
        self.q2 = self.q4 = 0.0
        self.y1, self.y3 = q1, q3

    def retarget(self, x1d: float, x2d: float, v1d: float, v2d: float) -> None:
        """A new setpoint (m) and its velocity (m/s) of the reference: the estimate and the
        last measurement are re-expressed in the new coordinates (8) (the carts' estimated
        positions and velocities do not change), so a step of the setpoint is no
        measurement jump for (44)."""
        d1, d3 = self.x1d - x1d, self.x2d - x2d
        self.q1 += d1
        self.y1 += d1
        self.q3 += d3
        self.y3 += d3
        self.q2 += self.v1d - v1d
        self.q4 += self.v2d - v2d
        self.x1d, self.x2d, self.v1d, self.v2d = x1d, x2d, v1d, v2d

    def advance(self, q1: float, q3: float, u: float, h: float) -> None:
        """(44) over ``h`` seconds (one period, more after a skipped tick), from the previous
        tick to this one: ``q1``, ``q3`` are measured now, ``u`` was held over the interval.
        With a moving setpoint (``v1d``, ``v2d`` of :meth:`retarget`) the carts' velocities
        are q2 + v1d, q4 + v2d: (44) integrates the plant's velocities, not the errors'."""
        v1d, v2d = self.v1d, self.v2d
        f = contact_force(self.q1 + self.x1d, self.q3 + self.x2d, self.k, self.c)
        w2 = self.q2 + v1d
        w4 = self.q4 + v2d
        d2 = self.b1 * (u - f) - self.a1 * w2
        d4 = self.b2 * f - self.a2 * w4
        if self.implicit:
            self.q1, w2 = self._implicit(h, q1, self.q1, w2, d2, self.k1, self.k2, self.k3,
                                         self.k4)
            self.q3, w4 = self._implicit(h, q3, self.q3, w4, d4, self.k5, self.k6, self.k7,
                                         self.k8)
            self.q2 = w2 - v1d
            self.q4 = w4 - v2d
        else:
            dt = h
            e1 = self.y1 - self.q1
            e3 = self.y3 - self.q3
            s1 = sign(e1)
            s3 = sign(e3)
            self.q1 += dt * (w2 + self.k1 * math.sqrt(abs(e1)) * s1 + self.k2 * e1)
            self.q2 += dt * (d2 + self.k3 * s1 + self.k4 * e1)
            self.q3 += dt * (w4 + self.k5 * math.sqrt(abs(e3)) * s3 + self.k6 * e3)
            self.q4 += dt * (d4 + self.k7 * s3 + self.k8 * e3)
        self.y1, self.y3 = q1, q3

    @staticmethod
    def _implicit(h: float, y: float, p: float, v: float, drift: float, ka: float, kb: float,
                  kc: float, kd: float) -> tuple[float, float]:
        """Backward-Euler step of one pair of (44) (position p, velocity v) with the error
        ``z = y − p⁺`` implicit: ``r = z (1 + T kb + T² kd) + T ka √|z| sign z + T² kc σ``,
        ``σ ∈ Sign(z)``, ``r = y − p − T v − T² drift``; ``z = 0`` when ``|r| <= T² kc``
        (T = ``h``)."""
        r = y - p - h * (v + h * drift)
        thr = h * h * kc
        if -thr <= r <= thr:
            return y, v + h * drift + r / h
        a = 1.0 + h * kb + h * h * kd
        b = h * ka
        w = (math.sqrt(b * b + 4.0 * a * (abs(r) - thr)) - b) / (2.0 * a)
        z, sg = (w * w, 1.0) if r > 0.0 else (-w * w, -1.0)
        return y - z, v + h * (drift + kc * sg + kd * z)
