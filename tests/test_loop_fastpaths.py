"""The shortcuts taken on the lockstep hot path give exactly the values of the plain formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ecp210.control.reaching import ReachingLaw
from ecp210.sim.sensors import Actuator
from ecp210.sim.settings import ActuatorSettings


@pytest.mark.parametrize(("alpha", "p"), [(10.0, 10.0), (1.0, 1.0), (3.0, 0.5), (1e6, 2.0),
                                          (1e-3, 7.0)])
def test_reaching_law_near_the_surface_is_the_formula_bit_for_bit(alpha: float, p: float) -> None:
    law = ReachingLaw(delta0=0.1, alpha=alpha, p=p)
    rng = np.random.default_rng(0)
    # |s| around the flat threshold (both sides), far below it, and the ordinary range
    s = np.concatenate([law.s_flat * rng.uniform(0.0, 2.0, 4000),
                        law.s_flat * rng.uniform(0.0, 1e-6, 500), rng.normal(0.0, 1.0, 2000)])
    s *= rng.choice([-1.0, 1.0], size=s.size)
    for v in s.tolist():
        a = abs(v)
        formula = 0.1 if a >= law.s_cut else 0.1 + 0.9 * math.exp(-alpha * a ** p)
        assert law(v) == formula, v
    assert law(0.0) == law(-0.0) == 0.1 + 0.9 * math.exp(-0.0)


def test_actuator_clamp_is_min_max_of_the_dac_levels() -> None:
    act = Actuator(ActuatorSettings(force_limit=5.0, newtons_per_count=5.0 / 2047))
    q, top, lim = act.quantum, act.max_counts, act.limit
    assert q > 0.0
    rng = np.random.default_rng(1)
    for u in np.concatenate([rng.normal(0.0, lim, 5000), [lim, -lim, lim * 2, -lim * 2, 0.0,
                                                           -0.0, q / 2, -q / 2]]).tolist():
        clipped = lim if u > lim else (-lim if u < -lim else u)
        c = clipped / q
        n = math.floor(abs(c) + 0.5) * (1 if c >= 0.0 else -1)
        assert act.force(u) == max(min(n, top), -top) * q, u
    assert act.force(math.nan) == act.force(math.inf) == 0.0
