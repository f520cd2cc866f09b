"""A plant's parameters as one float vector, the form the kernels take (``[plant]`` packed).

:func:`pack` lays a :class:`~ecp210.sim.settings.PlantSettings` out at the offsets below (a
sweep stacks one row per scenario); :func:`flows` computes the matrix exponentials of the
exact path's modes over a chunk (one table per period, computed once before the first step).
"""

from __future__ import annotations

import math

import numpy as np

from ecp210.sim.settings import Perturbation, PlantSettings

M1, M2, S1, S2, FC1, FC2, K, HC = range(8)
"""Masses, viscous σ0, Coulomb Fc, spring k and half the backlash c/2."""
PIECES, SUBSTEP, EXACT, MAX_CHUNK, DECOUPLES, PERTURBED, SINE1, SINE2 = range(8, 16)
"""Flags (1.0 / 0.0) and lengths: the spring has pieces (c > 0 and k > 0), the Moreau–Jean
substep, the exact integrator, the longest exponential chunk (``ρ T <= 0.1``), the spring can
be slack (closed forms of :mod:`ecp210.sim.gap`), any perturbation, each sine acting."""
W1, W2 = 16, 22
"""Offsets of the perturbations, each ``(kind, amplitude, ω, phase, t0, t1)``: ``t1`` the end
of a pulse (``t0 + duration``), ``inf`` for the other kinds."""
KIND, AMP, OM, PH, T0, T1 = range(6)
LAM1, DEN1, LAM2, DEN2 = 28, 29, 30, 31
"""Per cart ``λ = σ/m`` and ``λ² + ω²`` (the closed forms of :mod:`ecp210.sim.gap`)."""
SIZE = 32

SINE, PULSE = 3, 4
"""Codes of a sine and a pulse perturbation (``kind``)."""
KINDS = {"none": 0, "constant": 1, "step": 2, "sine": SINE, "pulse": PULSE}

RHO_CHUNK = 0.1
"""Chunks are short enough that ``ρ T <= RHO_CHUNK`` (ρ bounds the mode's rates)."""
MODES: list[tuple[int, int, int]] = [(c1, c2, pc) for c1 in (-1, 0, 1) for c2 in (-1, 0, 1)
                                     for pc in (-1, 0, 1)]
"""All modes ``(cart 1, cart 2, piece)``; index ``(c1 + 1) * 9 + (c2 + 1) * 3 + (piece + 1)``."""


def _sine(w: Perturbation) -> bool:
    return w.kind == "sine" and w.amplitude != 0.0


def pack_wave(w: Perturbation) -> np.ndarray:
    """The six entries of one perturbation in a parameter vector (offset ``W1`` or ``W2``)."""
    end = w.t0 + w.duration if w.kind == "pulse" else math.inf
    return np.array([KINDS[w.kind], w.amplitude, w.omega, w.phase, w.t0, end])


def pack(p: PlantSettings, out: np.ndarray | None = None) -> np.ndarray:
    """The parameter vector of ``p`` (written into ``out`` if given)."""
    v = np.zeros(SIZE) if out is None else out
    sine1, sine2 = _sine(p.w1), _sine(p.w2)
    rho = (p.sigma01 / p.m1 + p.sigma02 / p.m2 + math.sqrt(p.k * (1 / p.m1 + 1 / p.m2))
           + (p.w1.omega if sine1 else 0.0) + (p.w2.omega if sine2 else 0.0))
    pieces = p.c > 0.0 and p.k > 0.0
    v[:16] = (p.m1, p.m2, p.sigma01, p.sigma02, p.fc1, p.fc2, p.k, 0.5 * p.c, pieces,
              p.substep, p.integrator == "exact", RHO_CHUNK / rho if rho > 0.0 else math.inf,
              pieces or p.k == 0.0, p.w1.kind != "none" or p.w2.kind != "none", sine1, sine2)
    for at, w in ((W1, p.w1), (W2, p.w2)):
        v[at:at + 6] = pack_wave(w)
    for at, m, sigma, w in ((LAM1, p.m1, p.sigma01, p.w1), (LAM2, p.m2, p.sigma02, p.w2)):
        lam = sigma / m
        v[at:at + 2] = lam, lam ** 2 + w.omega ** 2
    return v


def chunks(p: np.ndarray, dt: float) -> tuple[int, float]:
    """``(n, T)``: a period ``dt`` is propagated in ``n`` chunks of ``T`` (``ρ T <= 0.1``)."""
    mc = p[MAX_CHUNK]
    n = 1 if dt <= mc else math.ceil(dt / mc - 1e-9)
    return n, dt / n


def mode_matrix(coef: tuple[float, ...], amp1: float, om1: float, amp2: float,
                om2: float) -> np.ndarray:
    """Generator of a mode (its :func:`ecp210.sim.exact.mode_coef`) for
    ``z = (x1, v1, x2, v2, 1, F1, F2, P1, Q1, P2, Q2)``: ``F`` the constant forces, ``(P, Q)
    = (sin, cos)`` of the sine perturbations (amplitudes ``amp``, angular frequencies ``om``),
    appended as inputs (Van Loan); shape ``(11, 11)``."""
    a1, al1, be1, ga1, im1, a2, al2, be2, ga2, im2, _, _ = coef
    M = np.zeros((11, 11))
    M[0, 1] = a1
    M[1, 0], M[1, 1], M[1, 2], M[1, 4], M[1, 5], M[1, 7] = be1, al1, -be1, ga1, im1, im1 * amp1
    M[2, 3] = a2
    M[3, 0], M[3, 2], M[3, 3], M[3, 4], M[3, 6], M[3, 9] = be2, -be2, al2, ga2, im2, im2 * amp2
    M[7, 8], M[8, 7] = om1, -om1
    M[9, 10], M[10, 9] = om2, -om2
    return M


def flows(p: np.ndarray, dt: float) -> np.ndarray:
    """``(27, 4, 11)``: the first four rows of every mode's exponentiated generator over the
    chunks of a period ``dt`` (one stacked exponential; the modes a plant without pieces
    never enters stay zero)."""
    from ecp210.sim.exact import mode_coef
    from ecp210.sim.expm import expm

    _, T = chunks(p, dt)
    out = np.zeros((27, 4, 11))
    todo = [i for i, m in enumerate(MODES) if p[PIECES] or m[2] == 1]
    amp1 = p[W1 + AMP] if p[SINE1] else 0.0
    amp2 = p[W2 + AMP] if p[SINE2] else 0.0
    mats = [mode_matrix(mode_coef(*MODES[i], p), amp1, p[W1 + OM], amp2, p[W2 + OM])
            for i in todo]
    out[todo] = expm(np.stack(mats) * T)[:, :4]
    return out
