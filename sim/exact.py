"""Event-driven exact propagation of model (1)-(5) (``integrator = "exact"``), as kernels.

Between events the plant is linear and time-invariant: each cart either slips in a fixed
direction (friction (4) is then ``σ v + Fc s``) or sticks (``v = 0``), and the dead-zone
spring (2)/(3) acts on one piece (gap, or ``k (d ∓ c/2)``). Such a *mode* is propagated
exactly: over a whole chunk (the control period, split if the dynamics is fast) by the
matrix exponential of the mode with the inputs (command, constant perturbation, sine
perturbation as an oscillator) appended to the state (Van Loan), computed once per mode and
period (:func:`ecp210.sim.params.flows`).

Events — a slipping cart reaching ``v = 0``, a stuck cart's applied force leaving
``[−Fc, Fc]``, ``d = x1 − x2`` crossing ``±c/2`` — are detected by a conservative Hermite bound
on each event function over the chunk; a suspect chunk is redone with a degree-9 Taylor
series of the mode flow (exact to rounding for ``ρ T <= 0.1``), whose event functions are
polynomials in time (:mod:`ecp210.sim.events`): the first root is bracketed on a grid and
refined, the mode switches there (a cart that stops gets ``v == 0.0`` exactly, and sticks iff
its applied force is within ``Fc``, the Filippov/Moreau choice) and propagation continues.
After ``MAX_EVENTS`` events in one chunk the Moreau–Jean substep scheme finishes the chunk.

Before all that, a period in which the spring is slack and provably stays slack (the carts
inside the backlash gap, or ``k = 0``) is taken by the 1-DOF closed forms of
:mod:`ecp210.sim.gap` (stop times analytic): a few float operations per period, events
included — the common case of a chattering sliding mode, whose cart 1 reverses in the gap.

:func:`advance` is the one plant step: the scalar plant of a single run calls it once a
period, the sweep's compiled loop once a period and scenario.
"""

from __future__ import annotations

import math

import numpy as np

from ecp210.jit import kernel, larger, smaller
from ecp210.sim.events import FORCE, MAX_EVENTS, PIECE, STOP, first_event, horner, taylor
from ecp210.sim.gap import slide
from ecp210.sim.moreau import substeps
from ecp210.sim.params import (
    DECOUPLES,
    DEN1,
    DEN2,
    EXACT,
    FC1,
    FC2,
    HC,
    LAM1,
    LAM2,
    M1,
    M2,
    MAX_CHUNK,
    OM,
    PERTURBED,
    PH,
    PIECES,
    S1,
    S2,
    SINE1,
    SINE2,
    T0,
    W1,
    W2,
    K,
)
from ecp210.sim.wave import constant_part, next_switch, rate, wave

BOUNDARY = 1e-13
"""Distance (m) from ``±c/2`` within which the spring piece is chosen by the direction of motion."""


@kernel
def spring_piece(d: float, dv: float, hc: float, pieces: float) -> int:
    """Spring piece of ``d = x1 − x2`` (``+1`` ``d >= c/2``, ``−1`` ``d <= −c/2``, ``0`` the
    gap); within ``BOUNDARY`` of ``±c/2`` the direction of motion ``dv`` decides; ``1``
    without piece structure (``pieces`` 0)."""
    if not pieces:
        return 1
    if abs(d - hc) <= BOUNDARY:
        return 1 if dv > 0.0 else 0
    if abs(d + hc) <= BOUNDARY:
        return -1 if dv < 0.0 else 0
    return 1 if d > hc else (-1 if d < -hc else 0)


@kernel
def spring(piece: int, p: np.ndarray) -> tuple[float, float]:
    """``(κ, e)`` of a spring piece: the contact force (2)/(3) there is ``κ (d − e)``."""
    flat = 1.0 - p[PIECES] * 1.0  # no piece structure (c = 0 or k = 0): one linear spring
    return (p[K] if piece != 0 else p[K] * flat), piece * p[HC] * p[PIECES]


@kernel
def cart_mode(v: float, g: float, fc: float) -> int:
    """Slip direction of a cart from its velocity, or at rest from its applied force ``g``:
    ``0`` (sticks) iff ``|g| <= Fc`` (Filippov/Moreau choice)."""
    if v > 0.0:
        return 1
    if v < 0.0:
        return -1
    if -fc <= g <= fc:
        return 0
    return 1 if g > 0.0 else -1


@kernel
def mode_coef(c1: int, c2: int, piece: int, p: np.ndarray) -> tuple[float, float, float, float,
                                                                    float, float, float, float,
                                                                    float, float, float, float]:
    """``(a1, al1, be1, ga1, im1, a2, al2, be2, ga2, im2, κ, e)`` of a mode:
    ``ẋ1 = a1 v1``, ``v̇1 = al1 v1 + be1 d + ga1 + im1 F1`` (all zero for a stuck cart),
    likewise cart 2, spring ``κ (d − e)``."""
    kap, e = spring(piece, p)
    m1, m2 = p[M1], p[M2]
    a1, a2 = (c1 != 0) * 1.0, (c2 != 0) * 1.0
    return (a1, -a1 * p[S1] / m1, -a1 * kap / m1, a1 * (kap * e - p[FC1] * c1) / m1, a1 / m1,
            a2, -a2 * p[S2] / m2, a2 * kap / m2, a2 * (-kap * e - p[FC2] * c2) / m2, a2 / m2,
            kap, e)


@kernel
def mode_index(c1: int, c2: int, piece: int) -> int:
    """Row of a mode in a :func:`ecp210.sim.params.flows` table."""
    return (c1 + 1) * 9 + (c2 + 1) * 3 + (piece + 1)


@kernel
def advance(x1: float, v1: float, x2: float, v2: float, t: float, u: float, dt: float,
            p: np.ndarray, fl: np.ndarray) -> tuple[float, float, float, float, bool]:
    """State after ``dt`` with the command ``u`` held from time ``t``, and whether the closed
    forms of the gap took the period; ``fl`` the :func:`~ecp210.sim.params.flows` of ``dt``.
    Dispatches on ``p[EXACT]``: the event-driven exact path, or Moreau–Jean substeps."""
    if not p[EXACT]:
        x1, v1, x2, v2 = substeps(x1, v1, x2, v2, t, u, dt, p)
        return x1, v1, x2, v2, False
    if p[DECOUPLES]:
        y1, w1, y2, w2, ok = decoupled(x1, v1, x2, v2, t, u, dt, p)
        if ok:
            return y1, w1, y2, w2, True
    mc = p[MAX_CHUNK]
    n = 1 if dt <= mc else math.ceil(dt / mc - 1e-9)
    T = dt / n
    for i in range(n):
        t0 = t + i * T
        t1 = t + (i + 1) * T
        s = next_switch(p, t0, t1)
        if s == math.inf:
            x1, v1, x2, v2 = chunk(x1, v1, x2, v2, t0, u, T, p, fl)
            continue
        a = t0
        while True:  # up to each perturbation switch inside the chunk, in order, then its end
            x1, v1, x2, v2 = events_path(select(x1, v1, x2, v2, a, u, p), x1, v1, x2, v2, a, u,
                                         smaller(s, t1) - a, p)
            if s == math.inf:
                break
            a = s
            s = next_switch(p, a, t1)
    return x1, v1, x2, v2, False


@kernel
def select(x1: float, v1: float, x2: float, v2: float, t: float, u: float,
           p: np.ndarray) -> tuple[int, int, int]:
    """The mode at a state: slip direction, or stick iff the applied force is within Fc."""
    piece = spring_piece(x1 - x2, v1 - v2, p[HC], p[PIECES])
    kap, e = spring(piece, p)
    f = kap * (x1 - x2 - e)
    return (cart_mode(v1, u + wave(p, W1, t) - f, p[FC1]),
            cart_mode(v2, wave(p, W2, t) + f, p[FC2]), piece)


@kernel
def _sine_phase(p: np.ndarray, w: int, on: float, t: float) -> tuple[float, float, float]:
    """``(amplitude, sin θ, cos θ)`` of a sine perturbation at ``t`` (``0, 0, 1`` when off)."""
    if on and t >= p[w + T0]:
        th = p[w + OM] * t + p[w + PH]
        return p[w + 1], math.sin(th), math.cos(th)
    return 0.0, 0.0, 1.0


@kernel
def decoupled(x1: float, v1: float, x2: float, v2: float, t: float, u: float, dt: float,
              p: np.ndarray) -> tuple[float, float, float, float, bool]:
    """The period in closed form (:mod:`ecp210.sim.gap`) if the spring is slack at the start
    and provably stays slack (both carts' ranges keep ``x1 − x2`` within ``±c/2``), each
    cart's motion is provable in closed form and no perturbation switches on inside; else
    ``ok`` false."""
    hc = p[HC]
    if p[PIECES] and spring_piece(x1 - x2, v1 - v2, hc, 1.0) != 0:
        return x1, v1, x2, v2, False
    f1, f2, a1, a2, sp1, cp1, sp2, cp2 = u, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0
    if p[PERTURBED]:
        if next_switch(p, t, t + dt) != math.inf:
            return x1, v1, x2, v2, False
        f1 += constant_part(p, W1, t)
        f2 = constant_part(p, W2, t)
        a1, sp1, cp1 = _sine_phase(p, W1, p[SINE1], t)
        a2, sp2, cp2 = _sine_phase(p, W2, p[SINE2], t)
    y1, w1, lo1, hi1, ok = slide(p[M1], p[LAM1], p[FC1], p[W1 + OM], p[DEN1], x1, v1, f1, a1,
                                 sp1, cp1, dt)
    if not ok:
        return x1, v1, x2, v2, False
    y2, w2, lo2, hi2, ok = slide(p[M2], p[LAM2], p[FC2], p[W2 + OM], p[DEN2], x2, v2, f2, a2,
                                 sp2, cp2, dt)
    if not ok:
        return x1, v1, x2, v2, False
    if p[PIECES] and (lo1 - hi2 < -hc or hi1 - lo2 > hc):
        return x1, v1, x2, v2, False
    return y1, w1, y2, w2, True


@kernel
def _row(fl: np.ndarray, m: int, r: int, x1: float, v1: float, x2: float, v2: float,
         g1: float, g2: float) -> float:
    """One state component after a chunk: row ``r`` of mode ``m``'s flow applied to the state
    and the constant inputs ``(1, F1, F2)`` (the sine inputs are added by the caller)."""
    return (fl[m, r, 0] * x1 + fl[m, r, 1] * v1 + fl[m, r, 2] * x2 + fl[m, r, 3] * v2
            + fl[m, r, 4] + fl[m, r, 5] * g1 + fl[m, r, 6] * g2)


@kernel
def chunk(x1: float, v1: float, x2: float, v2: float, t: float, u: float, T: float,
          p: np.ndarray, fl: np.ndarray) -> tuple[float, float, float, float]:
    """Propagate over ``[t, t + T]`` (no perturbation switch inside): first the whole chunk
    with the exponential of the starting mode; it stands if :func:`no_event` proves the
    chunk free of events, else the event path redoes it."""
    te = t + T
    sine = p[SINE1] or p[SINE2]
    if p[PERTURBED]:
        fa1, fa2, fb1, fb2 = u + wave(p, W1, t), wave(p, W2, t), u + wave(p, W1, te), wave(
            p, W2, te)
    else:
        fa1, fa2, fb1, fb2 = u, 0.0, u, 0.0
    piece = spring_piece(x1 - x2, v1 - v2, p[HC], p[PIECES])
    kap, e = spring(piece, p)
    f = kap * (x1 - x2 - e)
    c1, c2 = cart_mode(v1, fa1 - f, p[FC1]), cart_mode(v2, fa2 + f, p[FC2])
    if c1 == 0 and c2 == 0 and not sine:
        return x1, v1, x2, v2  # both stuck under constant forces: nothing moves
    m = mode_index(c1, c2, piece)
    if p[PERTURBED]:
        g1, g2 = u + constant_part(p, W1, t), constant_part(p, W2, t)
    else:
        g1, g2 = u, 0.0
    x1e, v1e = ((_row(fl, m, 0, x1, v1, x2, v2, g1, g2), _row(fl, m, 1, x1, v1, x2, v2, g1, g2))
                if c1 else (x1, 0.0))
    x2e, v2e = ((_row(fl, m, 2, x1, v1, x2, v2, g1, g2), _row(fl, m, 3, x1, v1, x2, v2, g1, g2))
                if c2 else (x2, 0.0))
    if sine:
        for j, w, on in ((7, W1, p[SINE1]), (9, W2, p[SINE2])):
            if on and t >= p[w + T0]:
                th = p[w + OM] * t + p[w + PH]
                sn, cs = math.sin(th), math.cos(th)
                if c1:
                    x1e += fl[m, 0, j] * sn + fl[m, 0, j + 1] * cs
                    v1e += fl[m, 1, j] * sn + fl[m, 1, j + 1] * cs
                if c2:
                    x2e += fl[m, 2, j] * sn + fl[m, 2, j + 1] * cs
                    v2e += fl[m, 3, j] * sn + fl[m, 3, j + 1] * cs
        ra1, ra2, rb1, rb2 = rate(p, W1, t), rate(p, W2, t), rate(p, W1, te), rate(p, W2, te)
    else:
        ra1 = ra2 = rb1 = rb2 = 0.0
    if no_event(c1, c2, piece, p, v1, v2, v1e, v2e, x1 - x2, v1 - v2, x1e - x2e, v1e - v2e,
                fa1, fa2, fb1, fb2, ra1, ra2, rb1, rb2, T):
        return x1e, v1e, x2e, v2e
    return events_path((c1, c2, piece), x1, v1, x2, v2, t, u, T, p)


@kernel
def no_event(c1: int, c2: int, piece: int, p: np.ndarray, v1: float, v2: float, v1e: float,
             v2e: float, d: float, dv: float, de: float, dve: float, fa1: float, fa2: float,
             fb1: float, fb2: float, ra1: float, ra2: float, rb1: float, rb2: float,
             T: float) -> bool:
    """Whether a chunk of length ``T`` in the mode ``(c1, c2, piece)`` provably has no event;
    velocities ``v``, ``d = x1 − x2`` and ``dv`` at its start, ``v…e``, ``de``, ``dve`` at its
    end, forces ``F1, F2`` ``fa…`` / ``fb…`` and the perturbations' rates ``ra…`` / ``rb…`` at
    both ends.

    Each event function (a slipping cart's ``s v``, a stuck cart's ``Fc − |F ∓ f|``, the
    spring piece's distance to ``±c/2``) has value ``g`` and rate ``ġ`` at both ends; a
    Hermite bound, ``min g − 4T/27 (|ġ0| + |ġ1|) > 0``, proves it has no root.
    """
    co = mode_coef(c1, c2, piece, p)
    kap, e = co[10], co[11]
    b = 4.0 / 27.0 * T
    ok = _margin(c1, v1, v1e, co[1], co[2], co[3], co[4], fa1, fb1, ra1, rb1, -kap, e, d, de,
                 dv, dve, p[FC1], b) > 0.0
    if ok:
        ok = _margin(c2, v2, v2e, co[6], co[7], co[8], co[9], fa2, fb2, ra2, rb2, kap, e, d,
                     de, dv, dve, p[FC2], b) > 0.0
    if not (ok and p[PIECES]):
        return ok
    hc = p[HC]
    sep = b * (abs(dv) + abs(dve))
    if piece == 1:
        return smaller(d, de) - hc - sep > 0.0
    if piece == -1:
        return -hc - larger(d, de) - sep > 0.0
    return hc - larger(abs(d), abs(de)) - sep > 0.0


@kernel
def _margin(c: int, v: float, ve: float, al: float, be: float, ga: float, im: float, fa: float,
            fb: float, ra: float, rb: float, skap: float, e: float, d: float, de: float,
            dv: float, dve: float, fc: float, b: float) -> float:
    """:func:`no_event`'s bound of one cart (its :func:`mode_coef` ``al, be, ga, im``, the
    force on it ``F ± κ (d − e)`` with ``skap = ±κ``): ``c v`` if it slips (its acceleration
    is the rate), ``Fc − |F ± κ (d − e)|`` if it sticks."""
    if c == 0:
        return (fc - larger(abs(fa + skap * (d - e)), abs(fb + skap * (de - e)))
                - b * (abs(ra + skap * dv) + abs(rb + skap * dve)))
    return (smaller(c * v, c * ve) - b * (abs(al * v + be * d + ga + im * fa)
                                          + abs(al * ve + be * de + ga + im * fb)))


@kernel
def switch_mode(c1: int, c2: int, piece: int, kind: int, which: int, g1: float, g2: float,
                fc1: float, fc2: float) -> tuple[int, int, int]:
    """The mode ``(c1, c2, piece)`` after an event (:data:`~ecp210.sim.events.STOP` …); a
    stopping cart sticks iff its applied force ``g`` is within ``Fc`` (Filippov), else slips
    the way ``g`` pushes."""
    if kind == PIECE:
        return c1, c2, (0 if piece != 0 else which)
    if kind == FORCE:
        s = 1 if which % 2 == 1 else -1
        return (s, c2, piece) if which // 2 == 0 else (c1, s, piece)
    if which == 0:
        return cart_mode(0.0, g1, fc1), c2, piece
    return c1, cart_mode(0.0, g2, fc2), piece


@kernel
def events_path(mode: tuple[int, int, int], x1: float, v1: float, x2: float, v2: float,
                t: float, u: float, T: float, p: np.ndarray) -> tuple[float, float, float, float]:
    """Propagate over ``[t, t + T]`` from ``mode``, locating and crossing every event."""
    c1, c2, piece = mode
    still = not (p[SINE1] or p[SINE2])
    for _ in range(MAX_EVENTS):
        co = mode_coef(c1, c2, piece, p)
        tc = taylor(co, x1, v1, x2, v2, t, u, p)
        tau, kind, which = first_event(c1, c2, piece, co[10], co[11], tc, T, p)
        if not tau <= T:
            return (horner(tc[0], T), horner(tc[1], T), horner(tc[2], T), horner(tc[3], T))
        x1, v1, x2, v2 = horner(tc[0], tau), horner(tc[1], tau), horner(tc[2], tau), horner(
            tc[3], tau)
        t += tau
        T -= tau
        f = co[10] * (x1 - x2 - co[11])
        c1, c2, piece = switch_mode(c1, c2, piece, kind, which, u + wave(p, W1, t) - f,
                                    wave(p, W2, t) + f, p[FC1], p[FC2])
        if kind == STOP:
            if which == 0:
                v1 = 0.0
            else:
                v2 = 0.0
        if T <= 0.0 or (c1 == 0 and c2 == 0 and still):
            return x1, v1, x2, v2
    return substeps(x1, v1, x2, v2, t, u, T, p)
