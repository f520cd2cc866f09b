"""PI baseline on the cart-2 error (the classical comparison of §1.2 / Rascón et al. 2016):
``u = kp (x2d − x2) + ki ∫ (x2d − x2) dt``, clamped to ``±umax``, with anti-windup by conditional
integration (the integral does not grow while the output is saturated in the error's direction)
and the integral's own contribution bounded by ``umax``."""

from __future__ import annotations

from ecp210.control.checks import require
from ecp210.settings import nonneg, positive


class PI:
    """Discrete PI (forward-Euler integral at the period) with output limit and anti-windup."""

    __slots__ = ("dt", "i_max", "integral", "ki", "kp", "umax")

    def __init__(self, *, kp: float, ki: float, umax: float, period: float) -> None:
        require("pi_kp", kp, nonneg(), "PI baseline")
        require("pi_ki", ki, nonneg(), "PI baseline")
        require("pi_umax", umax, positive(), "PI baseline")
        require("period", period, positive(), "PI baseline")
        self.kp, self.ki, self.umax, self.dt = float(kp), float(ki), float(umax), float(period)
        self.i_max = umax / ki if ki > 0.0 else 0.0
        self.integral = 0.0

    def reset(self) -> None:
        """Integral back to 0."""
        self.integral = 0.0

    def step(self, error: float) -> tuple[float, float, float]:
        """Output ``(u, u_p, u_i)`` for this error, then integrate (unless winding up)."""
        u_p = self.kp * error
        u_i = self.ki * self.integral
        raw = u_p + u_i
        umax = self.umax
        u = umax if raw > umax else (-umax if raw < -umax else raw)
        if u == raw or (raw > 0.0) != (error > 0.0):
            i = self.integral + self.dt * error
            self.integral = self.i_max if i > self.i_max else (-self.i_max if i < -self.i_max
                                                                else i)
        return u, u_p, u_i
