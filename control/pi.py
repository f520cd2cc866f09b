"""PI baseline on the cart-2 error (the classical comparison of §1.2 / Rascón et al. 2016)
and the limited P/I core of the PD / PID laws:
``u = kp (x2d − x2) + ki ∫ (x2d − x2) dt``, clamped to ``±umax``, with anti-windup by conditional
integration (the integral does not grow while the output is saturated in the error's direction)
and the integral's own contribution bounded by ``umax``."""

from __future__ import annotations

import numpy as np

from ecp210.control import kernel
from ecp210.control.checks import require
from ecp210.settings import nonneg, positive


class PI:
    """Discrete PI with output limit and anti-windup; the integral advances at each tick by the
    elapsed time times the previous tick's error (forward Euler). The kernel
    :func:`ecp210.control.kernel.pi_update` on this object's state and parameters."""

    __slots__ = ("prm", "st")

    def __init__(self, *, kp: float, ki: float, umax: float) -> None:
        require("pi_kp", kp, nonneg(), "PI baseline")
        require("pi_ki", ki, nonneg(), "PI baseline")
        require("pi_umax", umax, positive(), "PI baseline")
        self.prm = np.zeros(kernel.PARAMS)
        """Parameters (:mod:`ecp210.control.kernel` layout; a controller may hand its own)."""
        self.prm[[kernel.KP, kernel.KI, kernel.UMAX, kernel.I_MAX]] = (
            kp, ki, umax, umax / ki if ki > 0.0 else 0.0)
        self.st = np.zeros(kernel.STATE)

    def fill(self, prm: np.ndarray) -> np.ndarray:
        """Write the PI's entries of a controller parameter vector and return it."""
        idx = [kernel.KP, kernel.KI, kernel.UMAX, kernel.I_MAX]
        prm[idx] = self.prm[idx]
        return prm

    kp = property(lambda self: float(self.prm[kernel.KP]), doc="proportional gain (N/m)")
    ki = property(lambda self: float(self.prm[kernel.KI]), doc="integral gain (N/(m s))")
    umax = property(lambda self: float(self.prm[kernel.UMAX]), doc="output limit (N)")
    i_max = property(lambda self: float(self.prm[kernel.I_MAX]),
                     doc="bound of the integral, umax / ki (m s)")
    integral = property(lambda self: float(self.st[kernel.INTEGRAL]), doc="∫ e dt")

    def reset(self) -> None:
        """Integral back to 0."""
        self.st[[kernel.INTEGRAL, kernel.E_PREV, kernel.WINDING]] = 0.0

    def step(self, error: float, h: float, extra: float = 0.0) -> tuple[float, float, float]:
        """Integrate the previous error over the ``h`` seconds since the last tick (unless the
        output was saturated in its direction), then output ``(u, u_p, u_i)`` for ``error``;
        ``extra`` (N, e.g. a PID's derivative term) is added before the limit."""
        return kernel.pi_update(self.st, self.prm, error, h, extra)
