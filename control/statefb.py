"""Full-state feedback for the ``place`` and ``lqr`` controllers: design and estimator.

Linearisation: the plant (1) with the spring **engaged** (cart 1 pushing cart 2, the branch
``x1 − x2 ≥ c/2`` of the dead zone (2)) and viscous friction only; Coulomb friction (4) and the
backlash gap are left out. In the error coordinates ``e = [x1 − x1d, ẋ1, x2 − x2d, ẋ2]`` with
the setpoint map (9)/(10) (``x1d − x2d = c/2``, so the engaged spring force is
``k (e1 − e3)``)::

    ė = A e + B u,  A = [[0, 1, 0, 0], [−k/m1, −σ01/m1, k/m1, 0],
                         [0, 0, 0, 1], [k/m2, 0, −k/m2, −σ02/m2]],  B = [0, 1/m1, 0, 0]ᵀ

discretised with a zero-order hold at the control period (``scipy.signal.cont2discrete``) and
augmented with the integral of the cart-2 error, ``z⁺ = z + T e3`` (a proportional law alone
stops cart 2 wherever the Coulomb friction holds it, ~1 mm off with the default gains). The
gain ``u = −K [ê, z]`` comes from pole placement (``scipy.signal.place_poles``, five
continuous poles p mapped to exp(p T)) or from the discrete LQR
(``scipy.linalg.solve_discrete_are``, five weights).
The state estimate is a current estimator on the measured positions ``y = [e1, e3]``:
``ê⁺ = ê⁻ + L (y − C ê⁻)``, ``ê⁻ ← Ad ê⁺ + Bd u``, with L by pole placement (a Luenberger
observer) or the steady-state Kalman gain (``solve_discrete_are`` of the dual problem).

The design model ignores the gap and the Coulomb friction: inside the gap the estimator
predicts a spring force ``k (e1 − e3)`` that is not there, and only the integral brings cart 2
to x2d against the static friction, overshooting while it winds through the gap (measured in
docs/report.md, "Classical controllers").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ecp210.control.checks import require
from ecp210.control.model import Mechanics
from ecp210.errors import DesignError
from ecp210.settings import choice, positive

C_POS = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
"""The measured outputs: both cart positions (the encoders)."""


def engaged_model(model: Mechanics) -> tuple[np.ndarray, np.ndarray]:
    """Continuous ``(A, B)`` of the linearisation with the spring engaged (module docstring)."""
    m1, m2, k = model.m1, model.m2, model.k
    A = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [-k / m1, -model.sigma01 / m1, k / m1, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [k / m2, 0.0, -k / m2, -model.sigma02 / m2],
    ])
    B = np.array([[0.0], [1.0 / m1], [0.0], [0.0]])
    return A, B


def discretise(model: Mechanics, period: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold ``(Ad, Bd)`` of :func:`engaged_model` at ``period`` s."""
    require("period", period, positive(), "state-feedback design")
    from scipy.signal import cont2discrete  # scipy.signal (and scipy.stats): loaded by a design

    A, B = engaged_model(model)
    Ad, Bd, *_ = cont2discrete((A, B, C_POS, np.zeros((2, 1))), period, "zoh")
    return np.asarray(Ad), np.asarray(Bd)


def augment(Ad: np.ndarray, Bd: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Ad, Bd)`` with the fifth state z = ∫ e3 dt (forward Euler: z⁺ = z + T e3)."""
    Aa = np.zeros((5, 5))
    Aa[:4, :4] = Ad
    Aa[4, 2] = period
    Aa[4, 4] = 1.0
    return Aa, np.vstack([Bd, [[0.0]]])


def _check_poles(what: str, poles: np.ndarray) -> None:
    if not np.all(poles.real < 0.0):
        raise DesignError(f"{what} poles {poles.tolist()}: must all have a negative real part "
                          "(continuous time, rad/s)")


def place_gain(Ad: np.ndarray, Bd: np.ndarray, poles: np.ndarray, period: float) -> np.ndarray:
    """The K placing eig(Ad − Bd K) at exp(p T) for the continuous poles ``p`` (rad/s)."""
    from scipy.signal import place_poles

    _check_poles("[controller] place_poles:", poles)
    try:
        res = place_poles(Ad, Bd, np.exp(poles * period))
    except ValueError as exc:
        raise DesignError(f"[controller] place_poles = {poles.tolist()}: {exc}") from None
    return np.asarray(res.gain_matrix)


def lqr_gain(Ad: np.ndarray, Bd: np.ndarray, q: np.ndarray, r: float) -> np.ndarray:
    """The discrete LQR gain minimising Σ eᵀ diag(q) e + r u² (``solve_discrete_are``)."""
    from scipy.linalg import solve_discrete_are

    try:
        X = solve_discrete_are(Ad, Bd, np.diag(q), np.array([[r]]))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"[controller] lqr_q = {q.tolist()}, lqr_r = {r!r}: no stabilising "
                          f"solution ({exc})") from None
    K = np.linalg.solve(r + Bd.T @ X @ Bd, Bd.T @ X @ Ad)
    rad = float(np.abs(np.linalg.eigvals(Ad - Bd @ K)).max())
    if not rad < 1.0 - 1e-9:
        raise DesignError(f"[controller] lqr_q = {q.tolist()}, lqr_r = {r!r}: the loop is not "
                          f"asymptotically stable (spectral radius {rad:.12g}); every mode, the "
                          "integral of e3 included, needs a weight > 0 that it is seen through")
    return K


def observer_gain(Ad: np.ndarray, poles: np.ndarray, period: float) -> np.ndarray:
    """The 4x2 current-estimator L placing eig(Ad − L C Ad) at exp(p T) (Luenberger)."""
    from scipy.signal import place_poles

    _check_poles("[controller] observer_poles:", poles)
    try:
        res = place_poles(Ad.T, (C_POS @ Ad).T, np.exp(poles * period))
    except ValueError as exc:
        raise DesignError(f"[controller] observer_poles = {poles.tolist()}: {exc}") from None
    return np.asarray(res.gain_matrix).T


def kalman_gain(Ad: np.ndarray, Bd: np.ndarray, force_noise: float, position_noise: float
                ) -> np.ndarray:
    """The steady-state 4x2 Kalman gain (current form) for a white force disturbance of
    variance ``force_noise`` (N², entering like u) and position noise ``position_noise`` (m²)."""
    from scipy.linalg import solve_discrete_are

    Qw = force_noise * (Bd @ Bd.T) + 1e-18 * np.eye(4)
    Rv = position_noise * np.eye(2)
    try:
        P = solve_discrete_are(Ad.T, C_POS.T, Qw, Rv)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"Kalman filter: no stabilising solution ({exc})") from None
    return P @ C_POS.T @ np.linalg.inv(C_POS @ P @ C_POS.T + Rv)


@dataclass(frozen=True)
class StateFeedbackDesign:
    """What ``place`` / ``lqr`` computed (``ecp210 synth`` style report)."""

    law: str
    estimator: str
    period: float
    Ad: np.ndarray
    Bd: np.ndarray
    K: np.ndarray
    """1x5: u = −K [ê, z] (z = ∫ e3 dt)."""
    L: np.ndarray
    """4x2 estimator gain."""

    @property
    def eig_loop(self) -> np.ndarray:
        """eig of the augmented loop, engaged spring (discrete; |·| < 1 is stable)."""
        Aa, Ba = augment(self.Ad, self.Bd, self.period)
        return np.linalg.eigvals(Aa - Ba @ self.K)

    @property
    def eig_estimator(self) -> np.ndarray:
        """eig(Ad − L C Ad) (discrete; |·| < 1 is stable)."""
        return np.linalg.eigvals(self.Ad - self.L @ C_POS @ self.Ad)


def state_feedback_design(model: Mechanics, period: float, *, law: str, estimator: str,
                          place_poles: np.ndarray, lqr_q: np.ndarray, lqr_r: float,
                          observer_poles: np.ndarray, kf_force: float, kf_position: float
                          ) -> StateFeedbackDesign:
    """Gain and estimator for ``law`` (``"place"`` or ``"lqr"``) and ``estimator``
    (``"observer"`` or ``"kalman"``); DesignError naming the setting when a design fails."""
    require("law", law, choice("place", "lqr"), "state-feedback design")
    require("estimator", estimator, choice("observer", "kalman"), "state-feedback design")
    Ad, Bd = discretise(model, period)
    Aa, Ba = augment(Ad, Bd, period)
    if law == "place":
        K = place_gain(Aa, Ba, np.asarray(place_poles, dtype=float), period)
    else:
        K = lqr_gain(Aa, Ba, np.asarray(lqr_q, dtype=float), float(lqr_r))
    if estimator == "observer":
        L = observer_gain(Ad, np.asarray(observer_poles, dtype=float), period)
    else:
        L = kalman_gain(Ad, Bd, kf_force, kf_position)
    return StateFeedbackDesign(law, estimator, float(period), Ad, Bd, K, L)


class Estimator:
    """The current estimator of the design: :meth:`correct` with a measurement, then
    :meth:`predict` with the force applied until the next one (plain floats: a 4-state
    update per tick costs less in Python than numpy's call overhead, tools/bench_control.py)."""

    __slots__ = ("Ad", "Bd", "L", "e")

    def __init__(self, design: StateFeedbackDesign) -> None:
        self.Ad = tuple(tuple(float(v) for v in row) for row in design.Ad)
        self.Bd = tuple(float(v) for v in design.Bd[:, 0])
        self.L = tuple((float(a), float(b)) for a, b in design.L)
        self.e = [0.0, 0.0, 0.0, 0.0]

    def reset(self, e1: float, e3: float) -> None:
        """Start at the measured positions, both carts at rest."""
        self.e = [e1, 0.0, e3, 0.0]

    def correct(self, e1: float, e3: float) -> list[float]:
        """ê⁺ = ê⁻ + L (y − C ê⁻); returns ê⁺."""
        e = self.e
        r1, r3 = e1 - e[0], e3 - e[2]
        self.e = e = [x + la * r1 + lb * r3 for x, (la, lb) in zip(e, self.L, strict=True)]
        return e

    def predict(self, u: float) -> None:
        """ê⁻ of the next tick: Ad ê⁺ + Bd u."""
        e0, e1, e2, e3 = self.e
        self.e = [a0 * e0 + a1 * e1 + a2 * e2 + a3 * e3 + b * u
                  for (a0, a1, a2, a3), b in zip(self.Ad, self.Bd, strict=True)]
