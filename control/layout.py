"""The compiled controller kernels' signal vectors and law ids, by name (no numba here).

The signals a kernel writes each tick are the field tuples below, in order; every reader and
writer uses the ``SIG_*`` index of a name (:mod:`ecp210.control.kernel`, the controllers, the
sweep's compiled loop), never a literal position. The laws' declarations
(:mod:`ecp210.control.laws`) log them under these names.
"""

from __future__ import annotations

COMMON_FIELDS = ("x1d", "x2d", "q1", "q2", "q3", "q4", "qhat1", "qhat2", "qhat3", "qhat4",
                 "s", "n_s", "uinf")
"""Signals every controller reports first: setpoints (m), q of (8) as used by the law (q1, q3
measured, q2, q4 observed), the observer state q̂, s (14), N(s) (16) and u∞ (42)."""
SLIDING_FIELDS: tuple[str, ...] = (*COMMON_FIELDS, "u_visc", "u_spring", "u_lin", "u_hinf",
                                   "u_lam", "u_disc", "warmup")
"""Common signals, then the terms of (15) (they sum to u) and the warm-up flag (1.0 while 0 N
is held): what :func:`~ecp210.control.kernel.sliding_step` writes."""
PI_FIELDS: tuple[str, ...] = (*COMMON_FIELDS, "u_p", "u_i", "warmup")
"""Common signals (s = N(s) = u∞ = 0), then the PI terms and the warm-up flag."""
PD_FIELDS: tuple[str, ...] = (*COMMON_FIELDS, "u_p", "u_i", "u_d", "warmup")
"""Common signals (s = N(s) = u∞ = 0), then the P, I, D terms (before the limit) and the
warm-up flag: what :func:`~ecp210.control.kernel.pid_step` writes (``pi``: :data:`PI_FIELDS`)."""
(SIG_X1D, SIG_X2D, SIG_Q1, SIG_Q2, SIG_Q3, SIG_Q4, SIG_QHAT1, SIG_QHAT2, SIG_QHAT3, SIG_QHAT4,
 SIG_S, SIG_NS, SIG_UINF) = (COMMON_FIELDS.index(n) for n in (
    "x1d", "x2d", "q1", "q2", "q3", "q4", "qhat1", "qhat2", "qhat3", "qhat4", "s", "n_s",
    "uinf"))
"""Where each common signal is in a tick's signal vector; ``SIG_Q2`` and ``SIG_Q4`` are the
velocity estimates the safety supervisor checks (``Output.v1``, ``v2``)."""
SIG_U_VISC, SIG_U_SPRING, SIG_U_LIN, SIG_U_HINF, SIG_U_LAM, SIG_U_DISC, SIG_WARMUP = (
    SLIDING_FIELDS.index(n) for n in ("u_visc", "u_spring", "u_lin", "u_hinf", "u_lam",
                                      "u_disc", "warmup"))
"""The sliding laws' own signals."""
SIG_U_P, SIG_U_I, SIG_U_D, SIG_PD_WARMUP = (PD_FIELDS.index(n) for n in ("u_p", "u_i", "u_d",
                                                                         "warmup"))
SIG_PI_WARMUP = PI_FIELDS.index("warmup")
"""The PI / PD / PID signals."""
SIGNALS = max(len(SLIDING_FIELDS), len(PD_FIELDS))
"""Signals of one tick at most (the length of a kernel's signal vector)."""

STATE_FIELDS: tuple[str, ...] = (*COMMON_FIELDS, "ehat1", "ehat2", "ehat3", "ehat4", "z",
                                 "u_fb", "warmup")
"""The state-feedback laws' signals (a Python step, no kernel): common signals (q̂ of the
paper's observer, logged for comparison; s = N(s) = u∞ = 0), the estimate
ê = (x1 − x1d, ẋ1, x2 − x2d, ẋ2), z = ∫ q3 dt, −K [ê, z] before the limit and the warm-up
flag."""

SLIDING_LAW, PID_LAW = 0.0, 1.0
"""The kernels' law ids (``LAW`` of the parameter vector, a law's ``Law.kernel``):
:func:`~ecp210.control.kernel.sliding_step`, :func:`~ecp210.control.kernel.pid_step`."""
