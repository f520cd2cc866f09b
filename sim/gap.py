"""Closed forms for a cart that moves alone: inside the backlash gap (or with ``k = 0``) the
spring (2)/(3) exerts no force, so model (1) splits into two 1-DOF systems

    ``m v' = F(t) − σ v − Fc Sign(v)``,  ``F(t) = f + A sin(ω t + φ)``

(``f`` the held command plus a constant perturbation, ``A sin`` the sine perturbation (48)).
With ``λ = σ/m``, ``a = (f − Fc s)/m`` for a slip direction ``s`` and ``A' = A/m``, from ``(x, v)``:

    ``v(τ) = v e^{−λτ} + a Φ(τ) + A' Im[e^{iφ} (e^{iωτ} − e^{−λτ}) / (λ + iω)]``
    ``x(τ) = x + v Φ(τ) + a Ψ(τ) + A' Im[e^{iφ} ((e^{iωτ} − 1)/(iω) − Φ(τ)) / (λ + iω)]``

with ``Φ(τ) = (1 − e^{−λτ})/λ`` and ``Ψ(τ) = (τ − Φ(τ))/λ`` (``τ`` and ``τ²/2`` at ``σ = 0``).
A slipping cart whose net force opposes its motion over the whole period
(``s F(t) < Fc``) slows strictly monotonically, so it stops at most once, at

    ``t* = (m/σ) ln(1 − λ v / a)``  (``−v/a`` at ``σ = 0``; refined by Newton with a sine),

where ``v == 0.0`` exactly; it then sticks iff ``|F(t*)| <= Fc`` (Filippov/Moreau), or slips
the other way, now pushed along its motion for the rest of the period (no second stop).
A cart pushed along its motion over the whole period never stops. When neither can be proved
from the bound ``|F(t) − F(0)| <= |A| ω t`` (the force crosses ``±Fc`` inside the period), or
``λ² + ω² < 1e-6`` with a sine, :func:`slide` says so (``ok`` false) and the general
event-driven path of :mod:`ecp210.sim.exact` takes the period. Positions are monotone between
the stop and the ends, so the extremes of ``x`` over the period are among those three points:
the caller checks with them that ``x1 − x2`` stays in the gap.

A cart is given by ``(m, λ, Fc, ω, λ² + ω²)``, ``ω`` the angular frequency of its sine (the
amplitude is given per period).
"""

from __future__ import annotations

import math

from ecp210.jit import kernel, larger, smaller

SERIES = 1e-3
"""Below this ``λ τ``, ``Ψ`` is summed as a series (the closed form would cancel)."""
NEWTON = 12
"""Newton iterations at most for a stop time with a sine perturbation."""

Consts = tuple[float, float, float, float, float, float, float]


@kernel
def consts(lam: float, om: float, s: float) -> Consts:
    """``(E, Φ, Ψ, C1, C2, cos ωs, sin ωs)`` of an interval ``s``: ``E = e^{−λs}``, ``Φ``
    and ``Ψ`` of the module docstring (``Ψ`` summed as a series below ``λs = SERIES``),
    ``C1 = sin(ωs)/ω``, ``C2 = (1 − cos ωs)/ω`` (``s`` and 0 at ``ω = 0``)."""
    z = lam * s
    em = math.expm1(-z)
    p1 = -em / z if z > 0.0 else 1.0
    p2 = (z + em) / (z * z) if z > SERIES else 0.5 - z * (1 / 6 - z * (1 / 24 - z / 120))
    w = om * s
    sw = math.sin(w)
    if om != 0.0:
        return (1.0 + em, p1 * s, p2 * s * s, sw / om, 2.0 * math.sin(0.5 * w) ** 2 / om,
                math.cos(w), sw)
    return 1.0 + em, p1 * s, p2 * s * s, s, 0.0, math.cos(w), sw


@kernel
def flow(x: float, v: float, a: float, g: float, lam: float, om: float, sp: float, cp: float,
         k: Consts) -> tuple[float, float]:
    """``(x, v)`` after an interval with :func:`consts` ``k``, slipping with acceleration ``a``
    (friction included) under the sine of gain ``g = A / (m (λ² + ω²))`` with phase
    ``(sin, cos) = (sp, cp)`` at its start (the closed form of the module docstring)."""
    e, ph, ps, c1, c2, cw, sw = k
    xe, ve = x + v * ph + a * ps, v * e + a * ph
    if g != 0.0:  # no sine: nothing to add
        snw, csw = sp * cw + cp * sw, cp * cw - sp * sw
        d = c1 - ph
        ve = ve + g * (lam * (snw - e * sp) - om * (csw - e * cp))
        xe = xe + g * (lam * (sp * d + cp * c2) - om * (cp * d - sp * c2))
    return xe, ve


@kernel
def slide(m: float, lam: float, fc: float, om: float, den: float, x: float, v: float, f: float,
          amp: float, sp: float, cp: float, T: float) -> tuple[float, float, float, float, bool]:
    """``(x, v, min x, max x, ok)`` after ``T`` of the cart ``(m, λ, Fc, ω, λ² + ω²)`` under
    ``F = f + amp sin(θ)``, ``θ`` starting at ``(sin, cos) = (sp, cp)``; valid where ``ok``
    (the period can be taken in closed form, see the module docstring)."""
    f0 = f + amp * sp
    spread = abs(amp) * om * T
    if v == 0.0 and -fc <= f0 <= fc:
        return x, 0.0, x, x, abs(f0) + spread <= fc
    c = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else (1.0 if f0 > 0.0 else -1.0))
    b = c * f0 - fc
    a = (f - fc * c) / m
    g = amp / (m * (den if den > 0.0 else 1.0)) if amp != 0.0 else 0.0
    xe, ve = flow(x, v, a, g, lam, om, sp, cp, consts(lam, om, T))
    decel = b + spread < 0.0  # the net force opposes the motion throughout
    ok = (b >= spread or decel) and (amp == 0.0 or den >= 1e-6)  # or pushed along throughout
    lo, hi = smaller(x, xe), larger(x, xe)
    if ok and decel and c * ve <= 0.0:
        return _stopped(m, lam, fc, om, x, v, f, amp, sp, cp, c, a, g, T)
    return xe, ve, lo, hi, ok


@kernel
def _stopped(m: float, lam: float, fc: float, om: float, x: float, v: float, f: float,
             amp: float, sp: float, cp: float, c: float, a: float, g: float,
             T: float) -> tuple[float, float, float, float, bool]:
    """:func:`slide` of a cart that slows down with acceleration ``a`` (against its direction
    ``c``) and stops inside the period, at ``t* = (m/σ) ln(1 − λ v / a)`` (refined by Newton
    with a sine), then sticks or reverses (pushed along, no second stop)."""
    a0 = a + amp * sp / m
    z = -lam * v / a0
    tau = -v / a0 * (math.log1p(z) / z if z > 0.0 else 1.0)
    tau = smaller(larger(tau, 0.0), T)
    if amp != 0.0:
        for _ in range(NEWTON):
            kt = consts(lam, om, tau)
            _, vt = flow(0.0, v, a, g, lam, om, sp, cp, kt)
            dv = -lam * vt + a + amp * (sp * kt[5] + cp * kt[6]) / m
            step = vt / (dv if dv != 0.0 else 1.0)
            tau = smaller(larger(tau - step, 0.0), T)
            if abs(step) <= 1e-15 * T:
                break
    kt = consts(lam, om, tau)
    xs, _ = flow(x, v, a, g, lam, om, sp, cp, kt)
    rest = T - tau
    if amp != 0.0:
        sp, cp = sp * kt[5] + cp * kt[6], cp * kt[5] - sp * kt[6]
    fs = f + amp * sp
    spread = abs(amp) * om * rest
    lo, hi = smaller(x, xs), larger(x, xs)
    if -fc <= fs <= fc:
        return xs, 0.0, lo, hi, abs(fs) + spread <= fc
    c = -c  # reverses (c fs < Fc, so fs < −Fc c)
    xe, ve = flow(xs, 0.0, (f - fc * c) / m, g, lam, om, sp, cp, consts(lam, om, rest))
    return xe, ve, smaller(lo, xe), larger(hi, xe), c * fs - fc >= spread
