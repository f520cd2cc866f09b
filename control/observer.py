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

from typing import NamedTuple

import numpy as np

from ecp210.control import kernel
from ecp210.control.checks import require
from ecp210.control.model import Mechanics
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
    """Observer (44) in the error coordinates (8), driven by the measured q1, q3 and the command
    (the kernel :func:`ecp210.control.kernel.observe` on this object's state ``ob`` and
    parameters ``op``).

    ``start = "zero"``: q̂(0) = 0 as §6 states (the model then believes the carts sit at the
    setpoint); ``"measured"``: q̂1, q̂3 start at the measured positions, q̂2 = q̂4 = 0.
    """

    __slots__ = ("conditions", "implicit", "ob", "op", "start")

    def __init__(self, model: Mechanics, settings: ObserverSettings, *, x1d: float,
                 x2d: float) -> None:
        require("x1d", x1d, real(), "observer (44)")
        require("x2d", x2d, real(), "observer (44)")
        require("start", settings.start, choice("zero", "measured"), "observer (44)")
        require("discretisation", settings.discretisation, choice(*DISCRETISATIONS),
                "observer (44)")
        self.conditions = observer_conditions(settings)
        o = settings
        self.start = o.start
        self.implicit = o.discretisation == "implicit"
        self.op = np.array([o.k1, o.k2, o.k3, o.k4, o.k5, o.k6, o.k7, o.k8, self.implicit,
                            self.start == "measured", float(x1d), float(x2d), model.k, model.c,
                            model.sigma01 / model.m1, 1.0 / model.m1, model.sigma02 / model.m2,
                            1.0 / model.m2, 0.0, 0.0])
        """Parameters (:data:`ecp210.control.kernel.OBS_PARAMS` layout)."""
        self.ob = np.zeros(kernel.OBS_STATE)
        """State: q̂1..q̂4 and the previous measurement (a controller may hand its own view)."""

    q1 = property(lambda self: float(self.ob[kernel.Q1]), doc="q̂1 (m)")
    q2 = property(lambda self: float(self.ob[kernel.Q2]), doc="q̂2 (m/s)")
    q3 = property(lambda self: float(self.ob[kernel.Q3]), doc="q̂3 (m)")
    q4 = property(lambda self: float(self.ob[kernel.Q4]), doc="q̂4 (m/s)")
    x1d = property(lambda self: float(self.op[kernel.X1D]), doc="x1d (m) of (8)")
    x2d = property(lambda self: float(self.op[kernel.X2D]), doc="x2d (m) of (8)")
    v1d = property(lambda self: float(self.op[kernel.V1D]), doc="ẋ1d (m/s)")
    v2d = property(lambda self: float(self.op[kernel.V2D]), doc="ẋ2d (m/s)")

    def reset(self, q1: float, q3: float) -> None:
        """Initial estimate per ``start`` for the first measured q1, q3."""
        kernel.observer_reset(self.ob, self.op, q1, q3)

    def retarget(self, x1d: float, x2d: float, v1d: float, v2d: float) -> None:
        """A new setpoint (m) and its velocity (m/s) of the reference: the estimate and the
        last measurement are re-expressed in the new coordinates (8) (the carts' estimated
        positions and velocities do not change), so a step of the setpoint is no
        measurement jump for (44)."""
        kernel.observer_retarget(self.ob, self.op, x1d, x2d, v1d, v2d)

    def advance(self, q1: float, q3: float, u: float, h: float) -> None:
        """(44) over ``h`` seconds (one period, more after a skipped tick), from the previous
        tick to this one: ``q1``, ``q3`` are measured now, ``u`` was held over the interval.
        With a moving setpoint (``v1d``, ``v2d`` of :meth:`retarget`) the carts' velocities
        are q2 + v1d, q4 + v2d: (44) integrates the plant's velocities, not the errors'."""
        kernel.observe(self.ob, self.op, q1, q3, u, h)
