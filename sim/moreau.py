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

**Energy.** Without input (``u = w1 = w2 = 0``) the energy ``E = ½ m1 v1² + ½ m2 v2² + V(d)``
never increases. Per cart, ``½ m (v⁺² − v²) = m Δv v_θ − (θ − ½) m Δv²`` with
``v_θ = θ v⁺ + (1 − θ) v`` and ``m Δv = −h (±f̄ + σ v_θ + Fc s)``; the spring term satisfies
``V(d⁺) − V(d) = f̄ (d⁺ − d)`` (trapezoid on one piece) or ``<= f(d⁺) (d⁺ − d)`` (convexity of V,
implicit Euler), and ``d⁺ − d = h (v_θ1 − v_θ2)``, so the spring work cancels and
``ΔE <= −h Σ (σ_i v_θi² + Fc_i s_i v_θi) − (θ − ½) Σ m_i Δv_i² <= 0``: for ``θ = 1``,
``s_i v_i⁺ = |v_i⁺|``; for ``θ = ½`` acceptance guarantees ``s_i (v_i + v_i⁺) >= 0``. ∎
"""

from __future__ import annotations


def shrink(z: float, tau: float) -> float:
    """Soft threshold ``sign(z) max(|z| − τ, 0)``: the set-valued Coulomb law solved for ``z``."""
    if z > tau:
        return z - tau
    if z < -tau:
        return z + tau
    return 0.0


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
    if d > hc:
        kk, e = k, hc
    elif d < -hc:
        kk, e = k, -hc
    else:
        kk, e = 0.0, 0.0
    f0 = kk * (d - e + 0.25 * h * dv)
    g = 0.25 * kk * h * h
    r1 = m1 * v1 + h * (f1 - f0 - 0.5 * s1 * v1)
    r2 = m2 * v2 + h * (f2 + f0 - 0.5 * s2 * v2)
    a, b, z1, z2 = solve_friction(r1, r2, m1 + 0.5 * h * s1 + g, m2 + 0.5 * h * s2 + g, g,
                                  tau1, tau2)
    if z1 * v1 >= 0.0 and z2 * v2 >= 0.0:
        dn = d + 0.5 * h * (dv + a - b)
        if hc == 0.0 or (dn >= hc if d > hc else (dn <= -hc if d < -hc else -hc <= dn <= hc)):
            return x1 + 0.5 * h * (v1 + a), a, x2 + 0.5 * h * (v2 + b), b
    # --- implicit Euler: find the piece of d⁺ (unique solution, one piece is consistent)
    best = (0.0, 0.0)
    worst = _INF
    dp = d + h * dv
    for kk, e, lo, hi in _pieces(dp, k, hc):
        f0 = kk * (d - e)
        g = kk * h * h
        a, b, _, _ = solve_friction(m1 * v1 + h * (f1e - f0), m2 * v2 + h * (f2e + f0),
                                    m1 + h * s1 + g, m2 + h * s2 + g, g, tau1, tau2)
        dn = d + h * (a - b)
        miss = max(lo - dn, dn - hi, 0.0)
        if miss == 0.0:
            return x1 + h * a, a, x2 + h * b, b
        if not miss >= worst:  # also takes a NaN state through, to surface it
            best, worst = (a, b), miss
    a, b = best
    return x1 + h * a, a, x2 + h * b, b


_INF = float("inf")


def _pieces(dp: float, k: float, hc: float) -> list[tuple[float, float, float, float]]:
    """Quadratic pieces ``(k, e, lo, hi)`` of V, the one containing ``dp`` first."""
    if hc == 0.0:
        return [(k, 0.0, -_INF, _INF)]
    up = (k, hc, hc, _INF)
    gap = (0.0, 0.0, -hc, hc)
    low = (k, -hc, -_INF, -hc)
    if dp > hc:
        return [up, gap, low]
    if dp < -hc:
        return [low, gap, up]
    return [gap, up, low] if dp >= 0.0 else [gap, low, up]
