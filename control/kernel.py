"""The paper's controller as kernels: observer (44), surface (14), reaching law (16), law (15)
and u∞ (42), over a state vector and a parameter vector (the layouts below).

:func:`sliding_step` is one tick of ``smc-hinf`` / ``hinf`` / ``smc``, :func:`pid_step` one of
``pi`` / ``pd1`` / ``pid1`` / ``pd2``: the single run's controllers
(:mod:`ecp210.control.controllers`) call them once a tick, the sweep's compiled loop once a
tick and scenario (:func:`controller_step`); :class:`~ecp210.control.observer.Observer`,
:class:`~ecp210.control.surface.SlidingSurface`, :class:`~ecp210.control.smc.SlidingLaw` and
:class:`~ecp210.control.reaching.ReachingLaw` are thin objects around the same functions.
"""

from __future__ import annotations

import math

import numpy as np

from ecp210.control.layout import (
    PID_LAW,
    SIG_NS,
    SIG_PD_WARMUP,
    SIG_PI_WARMUP,
    SIG_Q1,
    SIG_Q2,
    SIG_Q3,
    SIG_Q4,
    SIG_QHAT1,
    SIG_QHAT2,
    SIG_QHAT3,
    SIG_QHAT4,
    SIG_S,
    SIG_U_D,
    SIG_U_DISC,
    SIG_U_HINF,
    SIG_U_I,
    SIG_U_LAM,
    SIG_U_LIN,
    SIG_U_P,
    SIG_U_SPRING,
    SIG_U_VISC,
    SIG_UINF,
    SIG_WARMUP,
    SIG_X1D,
    SIG_X2D,
    SIGNALS,
)
from ecp210.jit import kernel

# ---------------------------------------------------------------- observer (44)
Q1, Q2, Q3, Q4, Y1, Y3 = range(6)
"""Observer state: the estimate q̂ and the measured q1, q3 of the previous tick."""
OBS_STATE = 6
K1 = 0
"""Observer parameters: gains k1..k8 at ``K1 + j - 1``, then the flags and the model."""
IMPLICIT, MEASURED, X1D, X2D, MK, MC, A1, B1, A2, B2, V1D, V2D = range(8, 20)
"""Backward-Euler injection (1/0), start at the measured positions (1/0), setpoints, model
spring ``k`` and backlash ``c``, ``σ01/m1``, ``1/m1``, ``σ02/m2``, ``1/m2``, the setpoints'
velocities (0 for a constant setpoint; :func:`observer_retarget`)."""
OBS_PARAMS = 20

# ---------------------------------------------------------------- the sliding controller
IQ1, IUINF, I3, Q1_PREV, UINF_PREV, T_PREV, T_ON, U, STARTED, ACTIVE = range(6, 16)
"""Controller state after the observer's: the surface's integrals ∫q1, ∫u∞, the integral on
q3, last tick's q1 and u∞, the time base, the activation time, the last command, flags."""
CROSS_TO, CROSSING = 16, 17
"""Cart 1 on its way round the backlash gap (:func:`cross_step`): the x1d it goes to, a flag."""
STATE = 18
(LM1, SIGMA01, BETA, LAM, SLIDING, DELTA0, ALPHA, POW, S_CUT, S_FLAT, G1) = range(
    OBS_PARAMS, OBS_PARAMS + 11)
(KI3, I3_ZONE, I3_VMAX, PERIOD, MAX_GAP, WARMUP, RIG_TIME, S0_LITERAL) = range(
    G1 + 4, G1 + 12)
"""Controller parameters after the observer's: law (15) (m1, σ01, β, λ, sliding terms on),
reaching law (16) (δ0, α, p and its two thresholds), the u∞ gains at ``G1 .. G1 + 3``, the
integral on q3, the period and longest accepted tick interval, the warm-up, the rig time base
flag and the surface's start."""
LAW = S0_LITERAL + 1
"""Which controller the vector is of: :data:`~ecp210.control.layout.SLIDING_LAW` or
:data:`~ecp210.control.layout.PID_LAW` (a law's ``Law.kernel``)."""
A1D = LAW + 1
"""The setpoint's acceleration (m/s², the feed-forward of law (15); 0 for a constant one)."""
KP, KI, KD, UMAX, I_MAX, CART1, WITH_D = range(OBS_PARAMS, OBS_PARAMS + 7)
"""PI / PD / PID parameters (in place of the sliding law's): gains, output limit, bound of
the integral (``umax / ki``), the controlled cart (1/0: cart 1 to x1d, else cart 2 to x2d),
a derivative term (1/0)."""
INTEGRAL, E_PREV, WINDING = 6, 7, 8
"""PI state (in place of the surface's)."""
SIDE_BAND, SIDE_VMAX, SIDE_RATE = A1D + 1, A1D + 2, A1D + 3
"""Setpoint geometry from the state (:func:`choose_side`): how far (m) cart 2 may stand on
the wrong side of its target before cart 1 goes round the backlash gap (inf: never, the
planned side of :class:`~ecp210.control.reference.Reference` only), below which speed
(m/s) cart 2 counts as stopped there, and the speed (m/s) of x1d round the gap (0: a step)."""
PARAMS = SIDE_RATE + 1
SLIDING_GAINS = (BETA, LAM, DELTA0, ALPHA, POW, S_CUT, S_FLAT, KI3, I3_ZONE, I3_VMAX)
"""The entries of the sliding laws' gains a live change writes (their live keys are declared
in :mod:`ecp210.control.laws`)."""
PID_GAINS = (KP, KI, KD, UMAX, I_MAX)
"""The entries of the PI / PD / PID gains a live change writes (the integral stays)."""


@kernel
def sign(v: float) -> float:
    """Signum (5): 1, 0 or -1."""
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


@kernel
def contact_force(x1: float, x2: float, k: float, c: float) -> float:
    """Contact force of the spring with backlash, (2)/(3): ``k * deadzone(x1 - x2)``."""
    dx, h = x1 - x2, 0.5 * c
    return k * (dx - h if dx >= h else (dx + h if dx <= -h else 0.0))


@kernel
def observer_reset(ob: np.ndarray, op: np.ndarray, q1: float, q3: float) -> None:
    """Initial estimate for the first measured q1, q3 (``start``: measured or zero)."""
    ob[Q1] = q1 if op[MEASURED] else 0.0
    ob[Q3] = q3 if op[MEASURED] else 0.0
    ob[Q2] = ob[Q4] = 0.0
    ob[Y1], ob[Y3] = q1, q3


@kernel
def _implicit(h: float, y: float, p: float, v: float, drift: float, ka: float, kb: float,
              kc: float, kd: float) -> tuple[float, float]:
    """Backward-Euler step of one pair of (44) (position p, velocity v) with the error
    ``z = y − p⁺`` implicit: ``r = z (1 + T kb + T² kd) + T ka √|z| sign z + T² kc σ``,
    ``σ ∈ Sign(z)``, ``r = y − p − T v − T² drift``; ``z = 0`` when ``|r| <= T² kc``
    (T = ``h``)."""
    r = y - p - h * (v + h * drift)
    thr = h * h * kc
    if -thr <= r <= thr:
        return y, v + h * drift + r / h
    a = 1.0 + h * kb + h * h * kd
    b = h * ka
    w = (math.sqrt(b * b + 4.0 * a * (abs(r) - thr)) - b) / (2.0 * a)
    z, sg = (w * w, 1.0) if r > 0.0 else (-w * w, -1.0)
    return y - z, v + h * (drift + kc * sg + kd * z)


@kernel
def observe(ob: np.ndarray, op: np.ndarray, q1: float, q3: float, u: float, h: float) -> None:
    """(44) over ``h`` seconds from the previous tick to this one (in place): ``q1``, ``q3``
    measured now, ``u`` held over the interval; explicit Euler (the paper's) or the implicit
    injection (module docstring of :mod:`ecp210.control.observer`). With a moving setpoint
    (``V1D``, ``V2D``) the carts' velocities are q2 + v1d, q4 + v2d: (44) integrates the
    plant's velocities, not the errors'."""
    v1d, v2d = op[V1D], op[V2D]
    f = contact_force(ob[Q1] + op[X1D], ob[Q3] + op[X2D], op[MK], op[MC])
    w2 = ob[Q2] + v1d
    w4 = ob[Q4] + v2d
    d2 = op[B1] * (u - f) - op[A1] * w2
    d4 = op[B2] * f - op[A2] * w4
    k = op[K1:K1 + 8]
    if op[IMPLICIT]:
        ob[Q1], w2 = _implicit(h, q1, ob[Q1], w2, d2, k[0], k[1], k[2], k[3])
        ob[Q3], w4 = _implicit(h, q3, ob[Q3], w4, d4, k[4], k[5], k[6], k[7])
        ob[Q2] = w2 - v1d
        ob[Q4] = w4 - v2d
    else:
        e1 = ob[Y1] - ob[Q1]
        e3 = ob[Y3] - ob[Q3]
        s1 = sign(e1)
        s3 = sign(e3)
        ob[Q1] += h * (w2 + k[0] * math.sqrt(abs(e1)) * s1 + k[1] * e1)
        ob[Q2] += h * (d2 + k[2] * s1 + k[3] * e1)
        ob[Q3] += h * (w4 + k[4] * math.sqrt(abs(e3)) * s3 + k[5] * e3)
        ob[Q4] += h * (d4 + k[6] * s3 + k[7] * e3)
    ob[Y1], ob[Y3] = q1, q3


@kernel
def observer_retarget(ob: np.ndarray, op: np.ndarray, x1d: float, x2d: float, v1d: float,
                      v2d: float) -> None:
    """A new setpoint (m) and its velocity (m/s): the estimate and the last measurement are
    re-expressed in the new coordinates (8) (the carts' estimated positions and velocities do
    not change), so a step of the setpoint is no measurement jump for (44)."""
    d1 = op[X1D] - x1d
    d3 = op[X2D] - x2d
    ob[Q1] += d1
    ob[Y1] += d1
    ob[Q3] += d3
    ob[Y3] += d3
    ob[Q2] += op[V1D] - v1d
    ob[Q4] += op[V2D] - v2d
    op[X1D], op[X2D], op[V1D], op[V2D] = x1d, x2d, v1d, v2d


# ---------------------------------------------------------------- (16), (14), (15)
@kernel
def reaching(s: float, delta0: float, alpha: float, p: float, s_flat: float,
             s_cut: float) -> float:
    """N(s) of (16), ``δ0 + (1 − δ0) exp(−α |s|^p)``, in ``[δ0, 1]``: exactly 1 below
    ``s_flat`` and δ0 beyond ``s_cut`` (:class:`~ecp210.control.reaching.ReachingLaw`)."""
    a = abs(s)
    if a <= s_flat:
        return delta0 + (1.0 - delta0) * 1.0
    if a >= s_cut:
        return delta0
    return delta0 + (1.0 - delta0) * math.exp(-alpha * a ** p)


@kernel
def surface_reset(st: np.ndarray, literal: float, q1: float, q2: float) -> None:
    """Surface (14): its integrals at the activation instant (``s0``: paper-literal, so that
    s = 0, or zero)."""
    st[IQ1] = -(q1 + q2) if literal else 0.0
    st[IUINF] = 0.0


@kernel
def surface_value(st: np.ndarray, q1: float, q2: float) -> float:
    """s of (14), ``q1 + q2 + ∫q1 − ∫u∞``, for the current q1, q2 and integrals."""
    return q1 + q2 + st[IQ1] - st[IUINF]


@kernel
def surface_advance(st: np.ndarray, q1: float, uinf: float, h: float) -> None:
    """Both integrals of (14) over ``h`` seconds (explicit Euler: this tick's values held)."""
    st[IQ1] += h * q1
    st[IUINF] += h * uinf


@kernel
def law_terms(prm: np.ndarray, x1: float, x2: float, q1: float, q2: float, s: float,
              uinf: float, v1d: float, a1d: float
              ) -> tuple[float, float, float, float, float, float, float]:
    """The terms of (15) ``(σ01 (q2 + v1d), f(x1, x2), m1 (a1d − q1 − q2), m1 u∞, −m1 λ s,
    −m1 β/N(s) sign(s), N(s))`` for measured positions x1, x2, q1, q2 of (8), s, u∞ and the
    setpoint's velocity and acceleration: with a moving setpoint (15) cancels
    σ01 ẋ1 = σ01 (q2 + v1d) and imposes q̇2 = ẍ1 − a1d (both 0 extra for a constant one)."""
    m1 = prm[LM1]
    n_s = reaching(s, prm[DELTA0], prm[ALPHA], prm[POW], prm[S_FLAT], prm[S_CUT])
    if prm[SLIDING]:
        u_lam = -m1 * prm[LAM] * s
        u_disc = -m1 * prm[BETA] / n_s * sign(s)
    else:
        u_lam = u_disc = 0.0
    return (prm[SIGMA01] * (q2 + v1d), contact_force(x1, x2, prm[MK], prm[MC]),
            m1 * (a1d - (q1 + q2)), m1 * uinf, u_lam, u_disc, n_s)


@kernel
def choose_side(st: np.ndarray, prm: np.ndarray, x2: float, vmax: float) -> None:
    """Where cart 1 rests, from the state: a setpoint at rest (no velocity, no acceleration)
    has cart 1 at ``x1d = x2d ± c/2`` (:func:`~ecp210.control.model.x1d_at_rest`), the side
    that moves cart 2 towards its target. When cart 2 (at ``x2``, m) stands more than
    ``SIDE_BAND`` from the target on the side cart 1 cannot move it from -- the dead zone (2)
    leaves it there for good -- and moves slower than ``vmax`` (m/s, cart 2's observed speed
    q̂4), cart 1 takes the other side: x1d moves by c and the observer is re-expressed in the
    new coordinates (8) (:func:`observer_retarget`), as for a step of the setpoint. A moving
    setpoint keeps the side of the force it needs
    (:func:`~ecp210.control.model.x1d_for_motion`). The integrators keep their state, as at
    a step of a profile."""
    if prm[V1D] != 0.0 or prm[A1D] != 0.0:
        return
    x1d, x2d = prm[X1D], prm[X2D]
    e = x2d - x2
    if -prm[SIDE_BAND] <= e <= prm[SIDE_BAND] or not abs(st[Q4]) < vmax:
        return
    side = 1.0 if e > 0.0 else -1.0
    if (x1d - x2d) * side <= 0.0:
        goal = x2d + side * 0.5 * prm[MC]
        if prm[SIDE_RATE] > 0.0:
            st[CROSS_TO], st[CROSSING] = goal, 1.0
            observer_retarget(st, prm, x1d, x2d, side * prm[SIDE_RATE], 0.0)
        else:
            observer_retarget(st, prm, goal, x2d, 0.0, 0.0)


@kernel
def cross_step(st: np.ndarray, prm: np.ndarray, h: float) -> None:
    """x1d ``h`` s further round the gap at ``SIDE_RATE`` (a ramp with its velocity, as a moving
    setpoint of the reference: (8) re-expressed, :func:`observer_retarget`), held at the side
    :func:`choose_side` chose once there. Cart 1 then meets cart 2 at about that speed: a step of
    c would let the law cross the gap at its own speed and push cart 2 past its target again."""
    v = prm[V1D]
    x1d = prm[X1D] + v * h
    if (st[CROSS_TO] - x1d) * v <= 0.0:
        st[CROSSING] = 0.0
        observer_retarget(st, prm, st[CROSS_TO], prm[X2D], 0.0, 0.0)
    else:
        observer_retarget(st, prm, x1d, prm[X2D], v, 0.0)


@kernel
def retarget(st: np.ndarray, prm: np.ndarray, x1d: float, x2d: float, v: float,
             a: float) -> None:
    """The setpoint ``(x1d, x2d, v, a)`` of the reference from this tick on (``v``, ``a`` of
    x2d, taken for x1d's too): the observer re-expressed in its coordinates
    (:func:`observer_retarget`), the law's feed-forward (:func:`law_terms`) set. Once the
    run has started, a new setpoint at rest takes cart 1's side from where cart 2 was last
    measured (:func:`choose_side`, whatever cart 2's speed), not from the plan."""
    st[CROSSING] = 0.0
    observer_retarget(st, prm, x1d, x2d, v, v)
    prm[A1D] = a
    if st[STARTED]:
        choose_side(st, prm, st[Y3] + x2d, math.inf)


@kernel
def controller_reset(st: np.ndarray, prm: np.ndarray, x1: float, x2: float) -> None:
    """A new run from this sample: the observer starts, integrators and warm-up restart at the
    next step."""
    observer_reset(st, prm, x1 - prm[X1D], x2 - prm[X2D])
    st[U] = 0.0
    st[STARTED] = st[ACTIVE] = 0.0
    if prm[LAW] == PID_LAW:
        st[INTEGRAL] = st[E_PREV] = st[WINDING] = 0.0


@kernel
def tick(st: np.ndarray, prm: np.ndarray, t: float, x1: float, x2: float,
         ts: float) -> tuple[float, float, float]:
    """``(q1, q3, h)`` of a tick at time ``t`` on the sample ``(x1, x2)`` taken at rig time
    ``ts``: the measured errors (8) and the time since the previous tick (on the tick or the
    rig time base; one that does not advance or jumps by more than ``MAX_GAP`` counts as one
    period), over which the observer (44) advances (the first tick starts the warm-up clock
    instead). Before that, cart 1's side at rest is checked against where cart 2 stands
    (:func:`choose_side`)."""
    if st[CROSSING]:
        cross_step(st, prm, prm[PERIOD])
    elif st[STARTED]:
        choose_side(st, prm, x2, prm[SIDE_VMAX])
    q1 = x1 - prm[X1D]
    q3 = x2 - prm[X2D]
    now = ts if prm[RIG_TIME] else t
    if st[STARTED]:
        h = now - st[T_PREV]
        if not 0.0 < h <= prm[MAX_GAP]:
            h = prm[PERIOD]
        observe(st, prm, q1, q3, st[U], h)
    else:
        st[STARTED] = 1.0
        st[T_ON] = t + prm[WARMUP] - 0.5 * prm[PERIOD]
        h = prm[PERIOD]
    st[T_PREV] = now
    return q1, q3, h


@kernel
def sliding_step(st: np.ndarray, prm: np.ndarray, t: float, x1: float, x2: float, ts: float,
                 sig: np.ndarray) -> float:
    """One tick of (44), (14), (42), (16) and (15) at tick time ``t`` on the sample
    ``(x1, x2)`` taken at rig time ``ts``: the command (N); the signals into ``sig``.

    The observer advances by the time since the previous tick (on the tick or the rig time
    base; a time that does not advance or jumps by more than ``MAX_GAP`` counts as one
    period); 0 N is held until the activation time, where the surface's integrals start."""
    q1, q3, h = tick(st, prm, t, x1, x2, ts)
    q2, q4 = st[Q2], st[Q4]
    sig[:SIGNALS] = 0.0
    sig[SIG_X1D], sig[SIG_X2D], sig[SIG_Q1], sig[SIG_Q2], sig[SIG_Q3], sig[SIG_Q4] = (
        prm[X1D], prm[X2D], q1, q2, q3, q4)
    sig[SIG_QHAT1], sig[SIG_QHAT2], sig[SIG_QHAT3], sig[SIG_QHAT4] = st[Q1], q2, st[Q3], q4
    if st[ACTIVE]:
        surface_advance(st, st[Q1_PREV], st[UINF_PREV], h)
        if -prm[I3_ZONE] < q3 < prm[I3_ZONE] and -prm[I3_VMAX] < q4 < prm[I3_VMAX]:
            st[I3] += h * q3
    elif t < st[T_ON]:
        st[U] = 0.0
        sig[SIG_NS] = sig[SIG_WARMUP] = 1.0
        return 0.0
    else:
        st[ACTIVE] = 1.0
        surface_reset(st, prm[S0_LITERAL], q1, q2)
        st[I3] = 0.0
    g = prm[G1:G1 + 4]
    uinf = -(g[0] * q1 + g[1] * q2 + g[2] * q3 + g[3] * q4) - prm[KI3] * st[I3]
    s = surface_value(st, q1, q2)
    u_visc, u_spring, u_lin, u_hinf, u_lam, u_disc, n_s = law_terms(
        prm, x1, x2, q1, q2, s, uinf, prm[V1D], prm[A1D])
    u = u_visc + u_spring + u_lin + u_hinf + u_lam + u_disc
    st[U] = u
    st[Q1_PREV] = q1
    st[UINF_PREV] = uinf
    sig[SIG_S], sig[SIG_NS], sig[SIG_UINF] = s, n_s, uinf
    sig[SIG_U_VISC], sig[SIG_U_SPRING], sig[SIG_U_LIN] = u_visc, u_spring, u_lin
    sig[SIG_U_HINF], sig[SIG_U_LAM], sig[SIG_U_DISC] = u_hinf, u_lam, u_disc
    return u


@kernel
def pi_update(st: np.ndarray, prm: np.ndarray, error: float, h: float,
              extra: float) -> tuple[float, float, float]:
    """The limited PI core (:class:`~ecp210.control.pi.PI`): integrate the previous error over
    ``h`` (unless the output was saturated in its direction), then ``(u, u_p, u_i)`` for
    ``error``; ``extra`` (N, a derivative term) is added before the limit."""
    if not st[WINDING]:
        i = st[INTEGRAL] + h * st[E_PREV]
        lim = prm[I_MAX]
        st[INTEGRAL] = lim if i > lim else (-lim if i < -lim else i)
    u_p = prm[KP] * error
    u_i = prm[KI] * st[INTEGRAL]
    raw = u_p + u_i + extra
    umax = prm[UMAX]
    u = umax if raw > umax else (-umax if raw < -umax else raw)
    st[E_PREV] = error
    st[WINDING] = 1.0 if u != raw and (raw > 0.0) == (error > 0.0) else 0.0
    return u, u_p, u_i


@kernel
def pid_step(st: np.ndarray, prm: np.ndarray, t: float, x1: float, x2: float, ts: float,
             sig: np.ndarray) -> float:
    """One tick of ``pi`` / ``pd1`` / ``pid1`` / ``pd2``: ``u = kp e + ki ∫ e dt − kd v̂``
    (v̂ the observed velocity of the controlled cart), limited, after the warm-up; the signals
    (``PI_FIELDS`` / ``PD_FIELDS``) into ``sig``."""
    q1, q3, h = tick(st, prm, t, x1, x2, ts)
    if st[ACTIVE] or t >= st[T_ON]:
        st[ACTIVE] = 1.0
        error, v = (-q1, st[Q2]) if prm[CART1] else (-q3, st[Q4])
        u_d = -prm[KD] * v
        u, u_p, u_i = pi_update(st, prm, error, h, u_d)
        warm = 0.0
    else:
        u = u_p = u_i = u_d = 0.0
        warm = 1.0
    st[U] = u
    sig[:SIGNALS] = 0.0
    sig[SIG_X1D], sig[SIG_X2D], sig[SIG_Q1], sig[SIG_Q2], sig[SIG_Q3], sig[SIG_Q4] = (
        prm[X1D], prm[X2D], q1, st[Q2], q3, st[Q4])
    sig[SIG_QHAT1], sig[SIG_QHAT2], sig[SIG_QHAT3], sig[SIG_QHAT4] = (st[Q1], st[Q2], st[Q3],
                                                                      st[Q4])
    sig[SIG_U_P], sig[SIG_U_I] = u_p, u_i
    if prm[WITH_D]:
        sig[SIG_U_D], sig[SIG_PD_WARMUP] = u_d, warm
    else:
        sig[SIG_PI_WARMUP] = warm
    return u


@kernel
def controller_step(st: np.ndarray, prm: np.ndarray, t: float, x1: float, x2: float,
                    ts: float, sig: np.ndarray) -> float:
    """One tick of the controller the parameters are of (:data:`LAW`)."""
    if prm[LAW] == PID_LAW:
        return pid_step(st, prm, t, x1, x2, ts, sig)
    return sliding_step(st, prm, t, x1, x2, ts, sig)
