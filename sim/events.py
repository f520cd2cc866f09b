"""Events inside a chunk of the exact path (:mod:`ecp210.sim.exact`), as kernels: the Taylor
series of a mode's flow and the first root of its event functions.

Event functions are polynomials in the time ``s`` since the chunk's start: a slipping cart's
velocity (it stops), a stuck cart's applied force against ``±Fc`` (it breaks loose), and
``x1 − x2`` against ``±c/2`` (the spring piece changes). Each is skipped when its value cannot
reach zero within the chunk (``g0 > Σ |g_n| T^n``), else bracketed on a grid of ``SAMPLES``
points and refined (Newton inside the bracket, bisection when a step leaves it).
"""

from __future__ import annotations

import math

import numpy as np

from ecp210.jit import kernel
from ecp210.sim.params import AMP, FC1, FC2, HC, OM, PH, PIECES, SINE1, SINE2, T0, W1, W2
from ecp210.sim.wave import wave

DEGREE = 9
"""Degree of the Taylor series used inside chunks that contain an event (remainder
``<= (ρT)^10 / 10! < 3e-17`` relative for ``ρ T <= 0.1``)."""
SAMPLES = 8
"""Grid on which event functions are bracketed."""
MAX_EVENTS = 32
"""Events per chunk before the substep scheme takes over."""

STOP, FORCE, PIECE = 0, 1, 2
"""Kinds of event: a slipping cart stops (``which`` the cart), a stuck cart's applied force
reaches a limit (``which = 2 cart + (1 upwards, 0 downwards)``), ``x1 − x2`` reaches ``±c/2``
(``which`` the piece entered from the gap, ``0`` leaving a contact piece)."""


@kernel
def force_series(out: np.ndarray, f: float, on: bool, amp: float, om: float,
                 th: float) -> None:
    """Taylor coefficients in ``s`` (``DEGREE + 1``, into ``out``) of a force
    ``f + A (sin(θ + ω s) − sin θ)``: ``f`` its value now, the sine perturbation ``A sin(θ)``
    (48) acting where ``on``."""
    out[0] = f
    if not on:
        out[1:] = f - f
        return
    sn, cs = math.sin(th), math.cos(th)
    cyc = (sn, cs, -sn, -cs)
    c = amp
    for n in range(1, DEGREE + 1):
        c = c * (om / n)
        out[n] = c * cyc[n % 4]


@kernel
def taylor(co: tuple[float, ...], x1: float, v1: float, x2: float, v2: float, t: float,
           u: float, p: np.ndarray) -> np.ndarray:
    """Rows ``X1, V1, X2, V2, F1, F2``: Taylor coefficients in time of the flow of a mode
    (:func:`~ecp210.sim.exact.mode_coef` ``co``) from ``(x1, v1, x2, v2)`` at ``t`` and of
    both forces; the recurrence ``x_{n+1} = v_n / (n + 1)``,
    ``v_{n+1} = (al v_n + be d_n + ga [n = 0] + im F_n) / (n + 1)`` of each cart (a stuck
    cart's coefficients are all zero, hence its series: its position and zeros)."""
    tc = np.empty((6, DEGREE + 1))
    X1, V1, X2, V2, F1, F2 = tc[0], tc[1], tc[2], tc[3], tc[4], tc[5]
    force_series(F1, u + wave(p, W1, t), p[SINE1] != 0.0 and t >= p[W1 + T0], p[W1 + AMP],
                 p[W1 + OM], p[W1 + OM] * t + p[W1 + PH])
    force_series(F2, wave(p, W2, t), p[SINE2] != 0.0 and t >= p[W2 + T0], p[W2 + AMP],
                 p[W2 + OM], p[W2 + OM] * t + p[W2 + PH])
    al1, be1, ga1, im1 = co[1], co[2], co[3], co[4]
    al2, be2, ga2, im2 = co[6], co[7], co[8], co[9]
    X1[0], V1[0], X2[0], V2[0] = x1, v1, x2, v2
    for n in range(DEGREE):
        d = X1[n] - X2[n]
        k = 1.0 / (n + 1)
        X1[n + 1] = V1[n] * k
        V1[n + 1] = (al1 * V1[n] + be1 * d + ga1 + im1 * F1[n]) * k
        X2[n + 1] = V2[n] * k
        V2[n + 1] = (al2 * V2[n] + be2 * d + ga2 + im2 * F2[n]) * k
        ga1 = ga2 = 0.0
    return tc


@kernel
def horner(c: np.ndarray, s: float) -> float:
    """The polynomial ``Σ c_n s^n`` at ``s``."""
    acc = 0.0
    for i in range(len(c) - 1, -1, -1):
        acc = acc * s + c[i]
    return acc


@kernel
def reach(c: np.ndarray, s: float) -> float:
    """``Σ_{n>=1} |c_n| s^n``: bounds ``|p(σ) − p(0)|`` on ``[0, s]``."""
    acc = 0.0
    for i in range(len(c) - 1, 0, -1):
        acc = (acc + abs(c[i])) * s
    return acc


@kernel
def _horner_d(c: np.ndarray, s: float) -> tuple[float, float]:
    """Polynomial and derivative at ``s``."""
    p = dp = 0.0
    for i in range(len(c) - 1, -1, -1):
        dp = dp * s + p
        p = p * s + c[i]
    return p, dp


@kernel
def root(g: np.ndarray, lo: float, hi: float) -> float:
    """Smallest ``s`` found in ``(lo, hi]`` with ``g(s) < 0`` next to the root (``g(lo) >= 0``):
    Newton from the secant point, bisection when a step leaves the bracket; once the step is
    below the tolerance the far side of the root is probed, which closes the bracket."""
    glo, ghi = horner(g, lo), horner(g, hi)
    s = hi - ghi * (hi - lo) / (ghi - glo) if ghi != glo else 0.5 * (lo + hi)
    for _ in range(60):
        tol = 1e-15 + 1e-13 * hi
        if hi - lo <= tol:
            break
        if not lo < s < hi:
            s = 0.5 * (lo + hi)
        gs, ds = _horner_d(g, s)
        if gs < 0.0:
            hi = s
        else:
            lo = s
        step = gs / ds if ds != 0.0 else 0.0
        s -= step if abs(step) >= 0.5 * tol else (-0.5 * tol if gs >= 0.0 else 0.5 * tol)
    return hi


@kernel
def first_event(c1: int, c2: int, piece: int, kap: float, e: float, tc: np.ndarray, T: float,
                p: np.ndarray) -> tuple[float, int, int]:
    """Earliest ``(τ, kind, which)`` in ``(0, T]`` with an event function below zero
    (``τ = inf`` without one), for the mode ``(c1, c2, piece)`` (spring ``κ (d − e)``) and its
    :func:`taylor` rows ``tc``.

    Each event function is ``g(s) = g0 + sgn Σ_{n>=1} tail_n s^n``; it is skipped when
    ``g0 > Σ |tail_n| T^n`` (no root possible), else bracketed on a grid and refined.
    """
    G = np.empty((6, DEGREE + 1))  # candidate event functions, in the order they are tried
    kinds = np.empty(6, np.int64)
    whichs = np.empty(6, np.int64)
    n = 0
    D = tc[0] - tc[2]
    for i in range(2):
        c = c1 if i == 0 else c2
        V, F = tc[1 + 2 * i], tc[4 + i]
        if c:
            if c * V[0] <= reach(V, T):
                G[n, 0] = c * V[0]
                G[n, 1:] = float(c) * V[1:]
                kinds[n], whichs[n] = STOP, i
                n += 1
        else:
            sgn = -1.0 if i == 0 else 1.0
            fc = p[FC1] if i == 0 else p[FC2]
            tail = F + sgn * kap * D  # its first entry is not used
            phi = F[0] + sgn * kap * (D[0] - e)
            if fc - abs(phi) <= reach(tail, T):
                G[n, 0], G[n, 1:] = fc - phi, -tail[1:]
                kinds[n], whichs[n] = FORCE, 2 * i + 1
                G[n + 1, 0], G[n + 1, 1:] = fc + phi, tail[1:]
                kinds[n + 1], whichs[n + 1] = FORCE, 2 * i
                n += 2
    if p[PIECES]:
        hc = p[HC]
        first = n
        if piece == 1:
            G[n, 0], G[n, 1:] = D[0] - hc, D[1:]
            whichs[n] = 0
            n += 1
        elif piece == -1:
            G[n, 0], G[n, 1:] = -hc - D[0], -D[1:]
            whichs[n] = 0
            n += 1
        else:
            G[n, 0], G[n, 1:] = hc - D[0], -D[1:]
            G[n + 1, 0], G[n + 1, 1:] = D[0] + hc, D[1:]
            whichs[n], whichs[n + 1] = 1, -1
            n += 2
        kinds[first:n] = PIECE
        if G[first:n, 0].min() > reach(D, T):
            n = first
    best, bkind, bwhich = math.inf, 0, 0
    step = T / SAMPLES
    for j in range(n):
        g = G[j]
        lo = 0.0
        for q in range(1, SAMPLES + 1):
            s = T * q / SAMPLES
            if best < math.inf and s > best + step:
                break
            if horner(g, s) < 0.0:
                tau = root(g, lo, s)
                if tau < best:
                    best, bkind, bwhich = tau, kinds[j], whichs[j]
                break
            lo = s
    return best, bkind, bwhich
