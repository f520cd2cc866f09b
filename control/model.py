"""Model equations of the paper, shared by the controller and the simulated plant.

Plant (1): ``m1 x1'' + F1(x1') + f(x1, x2) = u + w1`` and ``m2 x2'' + F2(x2') = f(x1, x2) + w2``.
The functions here are pure and accept floats or numpy arrays alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from ecp210.settings import Settings, nonneg, param, real

T = TypeVar("T", float, np.ndarray)

MIN_MASS, MAX_MASS = 1e-3, 1e3
"""Cart masses allowed (kg): the rig's carts weigh ~1 kg; (1) divides by them, and a lighter
"cart" makes 1/m and the plant's step overflow."""


@dataclass(frozen=True)
class Mechanics(Settings):
    """Mechanical parameters of model (1)-(5); defaults are Table 1 of the paper."""

    m1: float = param(1.0, real(MIN_MASS, MAX_MASS), "first (actuated) cart mass", "kg")
    m2: float = param(0.6, real(MIN_MASS, MAX_MASS), "second (unactuated) cart mass", "kg")
    c: float = param(0.01, nonneg(), "backlash clearance", "m")
    sigma01: float = param(10.0, nonneg(), "viscous friction of cart 1", "kg/s")
    sigma02: float = param(17.0, nonneg(), "viscous friction of cart 2", "kg/s")
    fc1: float = param(0.1, nonneg(), "Coulomb friction level of cart 1", "N")
    fc2: float = param(0.1, nonneg(), "Coulomb friction level of cart 2", "N")
    k: float = param(375.0, nonneg(), "spring stiffness", "N/m")


def dead_zone(dx: T, c: float) -> T:
    """Dead-zone deflection of (2): ``dx - c/2`` above the gap, ``dx + c/2`` below, else 0."""
    h = 0.5 * c
    if isinstance(dx, np.ndarray):
        return np.where(dx >= h, dx - h, np.where(dx <= -h, dx + h, 0.0))  # type: ignore[return-value]
    return dx - h if dx >= h else (dx + h if dx <= -h else 0.0)  # type: ignore[return-value]


def contact_force(x1: T, x2: T, k: float, c: float) -> T:
    """Contact force of the spring with backlash, (2)/(3): ``f = k * deadzone(x1 - x2)``."""
    return k * dead_zone(x1 - x2, c)  # type: ignore[return-value]


def spring_energy(x1: T, x2: T, k: float, c: float) -> T:
    """Potential energy of the dead-zone spring, ``k/2 * deadzone(x1 - x2)**2`` (cf. (28))."""
    d = dead_zone(x1 - x2, c)
    return 0.5 * k * d * d  # type: ignore[return-value]


def sign(v: float) -> float:
    """Signum (5): 1, 0 or -1."""
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


def friction(v: T, sigma0: float, fc: float) -> T:
    """Viscous + Coulomb friction (4) with the single-valued sign (5) (used off the stick set)."""
    return sigma0 * v + fc * np.sign(v)


def x2d_from_x1d(x1d: float, c: float) -> float:
    """Setpoint map (9)/(10): the cart-2 position that rests against the spring for ``x1d``."""
    return 0.5 * (2.0 * x1d + abs(x1d - 0.5 * c) - abs(x1d + 0.5 * c))


def x1d_from_x2d(x2d: float, c: float) -> float:
    """Inverse of (9) for the user's setpoint: ``x1d = x2d ± c/2`` (``x1d = 0`` for ``x2d = 0``).

    (9) maps the whole interval ``|x1d| <= c/2`` to ``x2d = 0``; we pick its centre.
    """
    if x2d > 0.0:
        return x2d + 0.5 * c
    if x2d < 0.0:
        return x2d - 0.5 * c
    return 0.0


def delta_q(q1: float, q3: float, x1d: float, c: float) -> float:
    """``δq`` of (12): ``x1 - x2`` written in the error coordinates (8)."""
    return q1 - q3 - 0.5 * abs(x1d - 0.5 * c) + 0.5 * abs(x1d + 0.5 * c)


def x1d_at_rest(x2d: float, side: float, c: float) -> float:
    """Cart 1 at rest against the spring, on ``side`` of cart 2: ``x1d = x2d + side c/2``
    (``side`` +1 pushes cart 2 towards +x, −1 towards −x, 0 centres it in the gap). Cart 1
    ends on the side it pushed cart 2 from, so ``side`` is the sign of the last move; the
    inverse of (9) for a step from rest at 0, :func:`x1d_from_x2d`, is ``side = sign(x2d)``."""
    return x2d + 0.5 * c if side > 0.0 else (x2d - 0.5 * c if side < 0.0 else x2d)


def push_force(v: float, a: float, m: Mechanics) -> float:
    """The spring force that carries cart 2 along a motion (v, a) of (1):
    ``m2 a + σ02 v + Fc2 sign(v)`` (N)."""
    return m.m2 * a + m.sigma02 * v + m.fc2 * sign(v)


def x1d_for_motion(x2d: float, v: float, a: float, m: Mechanics, side: float) -> float:
    """The cart-1 setpoint that carries cart 2 along a moving setpoint (x2d, v, a): cart 1 on
    the side of the :func:`push_force` f, ``x1d = x2d + f/k ± c/2`` (the dead zone (2)
    inverted); with no force needed, :func:`x1d_at_rest` on ``side``."""
    f = push_force(v, a, m)
    if f == 0.0:
        return x1d_at_rest(x2d, side, m.c)
    return x2d + (f / m.k if m.k > 0.0 else 0.0) + (0.5 * m.c if f > 0.0 else -0.5 * m.c)
