"""H∞ stage (36)-(42): linearisation of (23), the perturbed Riccati equation (41) and the
feedback u∞ = −g2ᵀ P q of (42).

(41): ``P A + Aᵀ P + C1ᵀ C1 + P [(1/γ²) B1 B1ᵀ − B2 B2ᵀ] P + ε I = 0``. It is the continuous
algebraic Riccati equation ``Aᵀ P + P A − P B R⁻¹ Bᵀ P + Q = 0`` with ``B = [B2 B1]``,
``R = diag(1, −γ², …, −γ²)`` (indefinite) and ``Q = C1ᵀ C1 + ε I``, solved by scipy for its
stabilising solution (stable invariant subspace of the Hamiltonian).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ecp210.control.checks import require
from ecp210.control.model import Mechanics
from ecp210.control.settings import HinfSettings
from ecp210.errors import DesignError
from ecp210.settings import choice, either, matrix, nonneg, positive

P_PAPER = np.array([
    [23.3243, 1.4093, -18.7980, 0.0030],
    [1.4093, 1.1951, -0.5769, -0.0304],
    [-18.7980, -0.5769, 17.3192, 0.0006],
    [0.0030, -0.0304, 0.0006, 0.0300],
])
"""P_ε as printed in §6 (γ = 1, ρ = 1, ε = 0). It does NOT solve (41) (design.md #1)."""

G2 = {"e1": np.array([[1.0], [0.0], [0.0], [0.0]]), "e2": np.array([[0.0], [1.0], [0.0], [0.0]])}
"""Input direction of u∞: ``"e1"`` is g2 as printed in (37); ``"e2"`` is where (15) and (23)
actually inject u∞ (through q̇2), design.md #2."""

E_SLIDING = G2["e2"]
"""Where u∞ enters the reduced sliding dynamics (23): ``q̇2 = −q1 − q2 + u∞``."""


@dataclass(frozen=True)
class Plant39:
    """The linear data (39)/(40) of the H∞ problem."""

    A: np.ndarray
    """(36) linearised at 0: ∂Γ/∂q, the spring engaged."""
    B1: np.ndarray
    """g1(0) of (37): 4x4 with the single nonzero entry (4, 2) = 1."""
    B2: np.ndarray
    """g2(0), 4x1 (``e1`` or ``e2``)."""
    C1: np.ndarray
    """∂h1/∂q of (38): 2x4, ρ [0 0 1 0] in the second row."""


def gamma_matrix(model: Mechanics, *, spring: bool = True) -> np.ndarray:
    """A = ∂Γ/∂q (36); ``spring=False`` gives the same dynamics inside the backlash gap (f = 0)."""
    k = model.k if spring else 0.0
    m2 = model.m2
    return np.array([
        [0.0, 1.0, 0.0, 0.0],
        [-1.0, -1.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [k / m2, 0.0, -k / m2, -model.sigma02 / m2],
    ])


def plant39(model: Mechanics, *, rho: float, g2: str) -> Plant39:
    """A (36), B1 = g1, B2 = g2 (37), C1 = ∂h1/∂q (38) from the model parameters."""
    require("rho", rho, positive(), "H∞ stage (38)")
    require("g2", g2, choice(*G2), "H∞ stage (37)")
    B1 = np.zeros((4, 4))
    B1[3, 1] = 1.0
    C1 = np.zeros((2, 4))
    C1[1, 2] = rho
    return Plant39(gamma_matrix(model), B1, G2[g2].copy(), C1)


def riccati_residual(P: np.ndarray, plant: Plant39, *, gamma: float, eps: float) -> np.ndarray:
    """Left-hand side of (41) for a candidate P (zero for a solution)."""
    A, B1, B2, C1 = plant.A, plant.B1, plant.B2, plant.C1
    S = B1 @ B1.T / gamma**2 - B2 @ B2.T
    return P @ A + A.T @ P + C1.T @ C1 + P @ S @ P + eps * np.eye(4)


def relative_residual(P: np.ndarray, plant: Plant39, *, gamma: float, eps: float) -> float:
    """‖(41)‖_F divided by the sum of the norms of its terms (scale-free; 1e-16 is exact)."""
    A, B1, B2, C1 = plant.A, plant.B1, plant.B2, plant.C1
    S = B1 @ B1.T / gamma**2 - B2 @ B2.T
    scale = (np.linalg.norm(P @ A) * 2 + np.linalg.norm(C1.T @ C1)
             + np.linalg.norm(P @ S @ P) + eps * 2.0)
    return float(np.linalg.norm(riccati_residual(P, plant, gamma=gamma, eps=eps)) / scale)


def solve_riccati(plant: Plant39, *, gamma: float, eps: float) -> np.ndarray:
    """The stabilising solution of (41) (scipy, indefinite R); DesignError when none exists."""
    from scipy.linalg import solve_continuous_are  # loaded by a synthesis, not by every import

    require("gamma", gamma, positive(), "Riccati equation (41)")
    require("eps", eps, nonneg(), "Riccati equation (41)")
    B = np.hstack([plant.B2, plant.B1])
    R = np.diag([1.0] * plant.B2.shape[1] + [-gamma**2] * plant.B1.shape[1])
    Q = plant.C1.T @ plant.C1 + eps * np.eye(4)
    try:
        P = solve_continuous_are(plant.A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"Riccati equation (41): no stabilising solution for gamma = {gamma!r}"
                          f" ({exc})") from None
    return 0.5 * (P + P.T)


@dataclass(frozen=True)
class HinfDesign:
    """The P of (42) in use, its quality as a solution of (41), and the resulting loop."""

    source: str
    """``"paper"``, ``"synthesized"`` or ``"explicit"``."""
    g2: str
    P: np.ndarray
    K: tuple[float, float, float, float]
    """Row gain g2ᵀ P: u∞ = −(K1 q1 + K2 q2 + K3 q3 + K4 q4) (42); zeros when disabled."""
    residual: float
    """‖(41)‖_F of this P."""
    residual_max: float
    """max |entry| of (41) for this P."""
    residual_rel: float
    """:func:`relative_residual` of this P."""
    eig_P: np.ndarray
    eig_design: np.ndarray
    """eig(A − B2 B2ᵀ P): the loop (41) was designed for (u∞ entering through g2)."""
    eig_sliding: np.ndarray
    """eig of (23) with u∞ = −g2ᵀ P q entering q̇2, spring engaged (what the rig runs)."""
    eig_gap: np.ndarray
    """Same inside the backlash gap (f = 0): one eigenvalue at 0, cart 2 is not held (#7)."""

    @property
    def positive_definite(self) -> bool:
        """P = Pᵀ > 0."""
        return bool(np.allclose(self.P, self.P.T) and self.eig_P.min() > 0.0)

    @property
    def q1_per_q3(self) -> float:
        """Rest value q1/q3 of (23) in the gap: ``−K3/(1 + K1)`` (design.md #7)."""
        return -self.K[2] / (1.0 + self.K[0])


def hinf_design(model: Mechanics, *, gamma: float = 1.0, rho: float = 1.0, eps: float = 0.0,
                P: Any = "synthesized", g2: str = "e1", enabled: bool = True) -> HinfDesign:
    """Resolve P (``"paper"``, ``"synthesized"`` or a symmetric positive definite 4x4) for the
    model and weights, and evaluate it against (41). Raises DesignError naming what is wrong."""
    require("P", P, either(choice("paper", "synthesized"), matrix(4, 4)), "H∞ stage (42)")
    require("gamma", gamma, positive(), "Riccati equation (41)")
    require("eps", eps, nonneg(), "Riccati equation (41)")
    plant = plant39(model, rho=rho, g2=g2)
    if isinstance(P, str):
        source = P
        Pm = P_PAPER.copy() if P == "paper" else solve_riccati(plant, gamma=gamma, eps=eps)
    else:
        source = "explicit"
        Pm = np.array(P, dtype=float)
    eig_P = np.linalg.eigvalsh(0.5 * (Pm + Pm.T))
    if not np.allclose(Pm, Pm.T, rtol=1e-9, atol=1e-12) or eig_P.min() <= 0.0:
        raise DesignError(f"H∞ stage (42): P ({source}) must be symmetric positive definite; "
                          f"eigenvalues {np.array2string(eig_P, precision=4)}")
    res = riccati_residual(Pm, plant, gamma=gamma, eps=eps)
    rel = relative_residual(Pm, plant, gamma=gamma, eps=eps)
    if source == "synthesized" and not rel < 1e-6:
        raise DesignError(f"Riccati equation (41): the solver's P has relative residual {rel:.3g}"
                          f" for gamma = {gamma!r} (no reliable solution)")
    gain = (plant.B2.T @ Pm).ravel() if enabled else np.zeros(4)
    sliding = E_SLIDING @ gain[None, :]
    return HinfDesign(
        source=source, g2=g2, P=Pm,
        K=(float(gain[0]), float(gain[1]), float(gain[2]), float(gain[3])),
        residual=float(np.linalg.norm(res)), residual_max=float(np.abs(res).max()),
        residual_rel=rel, eig_P=eig_P,
        eig_design=np.linalg.eigvals(plant.A - plant.B2 @ plant.B2.T @ Pm),
        eig_sliding=np.linalg.eigvals(plant.A - sliding),
        eig_gap=np.linalg.eigvals(gamma_matrix(model, spring=False) - sliding),
    )


def hinf_from_settings(model: Mechanics, settings: HinfSettings) -> HinfDesign:
    """:func:`hinf_design` for the ``[hinf]`` section."""
    return hinf_design(model, gamma=settings.gamma, rho=settings.rho, eps=settings.eps,
                       P=settings.P, g2=settings.g2, enabled=settings.enabled)
