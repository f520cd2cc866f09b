"""Perturbation forces w(t) of (1) as kernels over a plant's parameter vector
(:mod:`ecp210.sim.params`): none, constant, step or sine, switched on at ``t0``, or a pulse,
on from ``t0`` to ``t1``; and the next switch of either perturbation (:func:`next_switch`)."""

from __future__ import annotations

import math

import numpy as np

from ecp210.jit import kernel
from ecp210.sim.params import AMP, KIND, OM, PH, SINE, T0, T1, W1, W2

NONE, CONSTANT, STEP = 0, 1, 2
"""Codes of the kinds (``SINE`` 3 and ``PULSE`` 4: :mod:`ecp210.sim.params`)."""


@kernel
def wave(p: np.ndarray, w: int, t: float) -> float:
    """``w(t)`` of the perturbation at offset ``w`` of ``p`` (``W1`` or ``W2``)."""
    kind = p[w + KIND]
    if kind == NONE or t < p[w + T0] or t >= p[w + T1]:
        return 0.0
    if kind == SINE:
        return p[w + AMP] * math.sin(p[w + OM] * t + p[w + PH])
    return p[w + AMP]


@kernel
def constant_part(p: np.ndarray, w: int, t: float) -> float:
    """The constant part of w at t (constant / step / pulse kinds)."""
    kind = p[w + KIND]
    return p[w + AMP] if kind != NONE and kind != SINE and p[w + T0] <= t < p[w + T1] else 0.0


@kernel
def rate(p: np.ndarray, w: int, t: float) -> float:
    """dw/dt (only a sine has one between switches)."""
    if p[w + KIND] != SINE or t < p[w + T0]:
        return 0.0
    return p[w + AMP] * p[w + OM] * math.cos(p[w + OM] * t + p[w + PH])


@kernel
def next_switch(p: np.ndarray, a: float, b: float) -> float:
    """The first time in ``(a, b)`` at which either perturbation switches on (``t0``) or a
    pulse ends (``t1``); ``inf`` if none does."""
    s = math.inf
    for w in (W1, W2):
        if p[w + KIND] != NONE:
            for e in (p[w + T0], p[w + T1]):
                if a < e < b and e < s:
                    s = e
    return s
