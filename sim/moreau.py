"""One Moreau–Jean substep of model (1)-(5), energy-dissipative and exact in sticking.

Unknowns are the end velocities ``a = v1⁺``, ``b = v2⁺``; positions follow
``x⁺ = x + h (θ v⁺ + (1 − θ) v)``. The Coulomb sign of (4)/(5) is the set ``Sign(v⁺)``
(``[-1, 1]`` at zero), so a stuck cart has ``v⁺ == 0.0`` exactly. Two schemes per substep:

* **trapezoidal** (``θ = 1/2``, second order): the spring enters through its discrete gradient
  ``f̄ = (V(d⁺) − V(d)) / (d⁺ − d)``, which is the linear ``k ((d + d⁺)/2 − e)`` as long as
  ``d = x1 − x2`` and ``d⁺`` stay on one quadratic piece of the dead-zone energy
  ``V = k/2 deadzone(d)²`` (2)/(3) (``e = ±c/2``, or ``k = 0`` inside the gap). Accepted only if
  ``d⁺`` stays on that piece and no friction multiplier opposes the start velocity
  (``s_i v_i >= 0``: no velocity reversal inside the substep);
* **implicit Euler** (``θ = 1``, the classical Moreau–Jean scheme) otherwise — at contact, stick
  and reversal events, a few substeps per event — with the spring at the end point ``f(d⁺)``.

Both are the optimality conditions of a strongly convex problem in ``(a, b)``
(``½ aᵀMa − rᵀa + h Fc1 |a| + h Fc2 |b|``, ``M`` symmetric positive definite), so the solution
exists and is unique; :func:`solve_friction` computes it exactly in closed form.

Every function is a compiled kernel on floats (:mod:`ecp210.jit`); :func:`substeps` is the
one substep loop of the ``substep`` integrator and of the exact path's fallback.

**Energy.** Without input (``u = w1 = w2 = 0``) the energy ``E = ½ m1 v1² + ½ m2 v2² + V(d)``
never increases. Per cart, ``½ m (v⁺² − v²) = m Δv v_θ − (θ − ½) m Δv²`` with
``v_θ = θ v⁺ + (1 − θ) v`` and ``m Δv = −h (±f̄ + σ v_θ + Fc s)``; the spring term satisfies
``V(d⁺) − V(d) = f̄ (d⁺ − d)`` (trapezoid on one piece) or ``<= f(d⁺) (d⁺ − d)`` (convexity of V,
implicit Euler), and ``d⁺ − d = h (v_θ1 − v_θ2)``, so the spring work cancels and
``ΔE <= −h Σ (σ_i v_θi² + Fc_i s_i v_θi) − (θ − ½) Σ m_i Δv_i² <= 0``: for ``θ = 1``,
``s_i v_i⁺ = |v_i⁺|``; for ``θ = ½`` acceptance guarantees ``s_i (v_i + v_i⁺) >= 0``. ∎
"""

from __future__ import annotations

import numpy as np

from ecp210.jit import kernel, larger
from ecp210.sim.params import FC1, FC2, HC, M1, M2, S1, S2, SUBSTEP, W1, W2, K
from ecp210.sim.wave import wave

_INF = float("inf")


@kernel
def shrink(z: float, tau: float) -> float:
    """Soft threshold ``sign(z) max(|z| − τ, 0)``: the set-valued Coulomb law solved for ``z``."""
    return z - tau if z > tau else (z + tau if z < -tau else 0.0)


@kernel
def solve_friction(r1: float, r2: float, a1: float, a2: float, g: float, tau1: float,
                   tau2: float) -> tuple[float, float, float, float]:
    """Exact solution of ``a1 a − g b + τ1 s1 = r1``, ``−g a + a2 b + τ2 s2 = r2``, s ∈ Sign(v⁺).

    Returns ``(a, b, z1, z2)`` where ``z_i`` is the force-like term the friction of cart ``i``
    has to balance (``|z_i| <= τ_i`` iff that cart sticks; ``sign(z_i)`` is its slip direction).
    Cart 1 sticks iff ``|r1 + g b0| <= τ1`` with ``b0`` cart 2's response to a stuck cart 1
    (the reduced problem in ``a`` is convex, its subgradient at 0 decides); otherwise cart 1
    slips in the direction ``s1 = sign(z1)`` and cart 2 solves a scalar Coulomb problem.
    """
    b0 = shrink(r2, tau2) / a2
    z1 = r1 + g * b0
    if -tau1 <= z1 <= tau1:
        return 0.0, b0, z1, r2
    t1 = tau1 if z1 > 0.0 else -tau1
    q = g / a1
    z2 = r2 + q * (r1 - t1)
    b = shrink(z2, tau2) / (a2 - g * q)
    a = (r1 - t1 + g * b) / a1
    if a * t1 < 0.0:  # rounding at the stick boundary
        a = 0.0
    return a, b, z1, z2


@kernel
def substep(x1: float, v1: float, x2: float, v2: float, f1: float, f2: float, f1e: float,
            f2e: float, h: float, m1: float, m2: float, s1: float, s2: float, tau1: float,
            tau2: float, k: float, hc: float) -> tuple[float, float, float, float]:
    """Advance ``(x1, v1, x2, v2)`` by ``h``.

    ``f1 = u + w1``, ``f2 = w2`` at mid-step (trapezoid), ``f1e``/``f2e`` at the end (implicit
    Euler); ``s_i = σ_i``, ``τ_i = h Fc_i``, ``hc = c/2``.
    """
    d = x1 - x2
    dv = v1 - v2
    # --- trapezoid on the quadratic piece of d
    up, low = d > hc, d < -hc
    kk = k if up or low else 0.0
    e = hc if up else (-hc if low else 0.0)
    f0 = kk * (d - e + 0.25 * h * dv)
    g = 0.25 * kk * h * h
    r1 = m1 * v1 + h * (f1 - f0 - 0.5 * s1 * v1)
    r2 = m2 * v2 + h * (f2 + f0 - 0.5 * s2 * v2)
    a, b, z1, z2 = solve_friction(r1, r2, m1 + 0.5 * h * s1 + g, m2 + 0.5 * h * s2 + g, g,
                                  tau1, tau2)
    dn = d + 0.5 * h * (dv + a - b)
    same = (dn >= hc) if up else ((dn <= -hc) if low else (-hc <= dn <= hc))
    if z1 * v1 >= 0.0 and z2 * v2 >= 0.0 and (hc == 0.0 or same):
        return x1 + 0.5 * h * (v1 + a), a, x2 + 0.5 * h * (v2 + b), b
    # --- implicit Euler where the trapezoid is not accepted
    ea, eb = _euler(d, dv, v1, v2, f1e, f2e, h, m1, m2, s1, s2, tau1, tau2, k, hc)
    return x1 + h * ea, ea, x2 + h * eb, eb


@kernel
def _candidate(d: float, v1: float, v2: float, f1: float, f2: float, h: float, m1: float,
               m2: float, s1: float, s2: float, tau1: float, tau2: float, kk: float, e: float,
               lo: float, hi: float) -> tuple[float, float, float]:
    """End velocities on one quadratic piece ``(κ, e, lo, hi)`` of V and how far ``d⁺`` misses
    the piece (0 when it lies on it)."""
    f0 = kk * (d - e)
    g = kk * h * h
    a, b, _, _ = solve_friction(m1 * v1 + h * (f1 - f0), m2 * v2 + h * (f2 + f0),
                                m1 + h * s1 + g, m2 + h * s2 + g, g, tau1, tau2)
    dn = d + h * (a - b)
    return a, b, larger(larger(lo - dn, dn - hi), 0.0)


@kernel
def _pick(c: bool, p: tuple[float, float, float],
          q: tuple[float, float, float]) -> tuple[float, float, float]:
    """The candidate ``p`` where ``c`` holds, else ``q``."""
    return p if c else q


@kernel
def _euler(d: float, dv: float, v1: float, v2: float, f1: float, f2: float, h: float,
           m1: float, m2: float, s1: float, s2: float, tau1: float, tau2: float, k: float,
           hc: float) -> tuple[float, float]:
    """End velocities of the implicit-Euler substep: the solution on each quadratic piece
    ``(k, e, lo, hi)`` of V, taken from the piece whose ``d⁺`` lies on it (the unique
    solution; one piece is consistent). Pieces are tried in the order of the predicted
    ``d + h dv`` (its own piece first), least miss wins, the first on ties (a NaN state goes
    through, to surface it). Without backlash (``c = 0``) all three are the one linear spring.
    """
    flat = hc == 0.0
    up = _candidate(d, v1, v2, f1, f2, h, m1, m2, s1, s2, tau1, tau2, k, hc,
                    -_INF if flat else hc, _INF)
    gap = _candidate(d, v1, v2, f1, f2, h, m1, m2, s1, s2, tau1, tau2, k if flat else 0.0,
                     0.0, -_INF if flat else -hc, _INF if flat else hc)
    low = _candidate(d, v1, v2, f1, f2, h, m1, m2, s1, s2, tau1, tau2, k, -hc, -_INF,
                     _INF if flat else -hc)
    dp = d + h * dv
    fu, fl, pos = dp > hc, dp < -hc, dp >= 0.0
    best = _pick(fu, up, _pick(fl, low, gap))
    cand = _pick(fu or fl, gap, _pick(pos, up, low))
    best = _pick(cand[2] >= best[2], best, cand)
    cand = _pick(fu, low, _pick(fl, up, _pick(pos, low, up)))
    best = _pick(cand[2] >= best[2], best, cand)
    return best[0], best[1]


@kernel
def substeps(x1: float, v1: float, x2: float, v2: float, t: float, u: float, T: float,
             p: np.ndarray) -> tuple[float, float, float, float]:
    """State after ``[t, t + T]`` with the force ``u`` held, in substeps of about
    ``p[SUBSTEP]`` (``p`` a plant's parameters, :mod:`ecp210.sim.params`)."""
    n = max(1, round(T / p[SUBSTEP]))
    h = T / n
    tau1, tau2 = h * p[FC1], h * p[FC2]
    m1, m2, s1, s2, k, hc = p[M1], p[M2], p[S1], p[S2], p[K], p[HC]
    for i in range(n):
        tm = t + (i + 0.5) * h
        te = t + (i + 1) * h
        x1, v1, x2, v2 = substep(x1, v1, x2, v2, u + wave(p, W1, tm), wave(p, W2, tm),
                                 u + wave(p, W1, te), wave(p, W2, te), h, m1, m2, s1, s2,
                                 tau1, tau2, k, hc)
    return x1, v1, x2, v2
