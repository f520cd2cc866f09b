"""The SIL rig's tick as one compiled function: encoder -> DAC -> actuator -> delay -> plant.

The plant's state is a public vector (:data:`T`, :data:`X1`, :data:`V1`, :data:`X2`,
:data:`V2`: s, m, m/s; :attr:`ecp210.sim.plant.Plant.vector`), the rig's sensor and command
scales another (:func:`rig_vector`). :func:`run` holds a force through the actuation delay
while the plant (1)-(5) advances in steps of the rig's quantum (:func:`ecp210.sim.exact.advance`);
the single run's ``sim://`` firmware runs its plant with it (``ecp210.drivers.box.firmware``) and
:func:`tick` -- the DAC's counts as the actuator's force, :func:`run` to the next tick, the
encoders' counts there -- is the lockstep tick the sweep's compiled loop calls
(``ecp210.rig.lab.kernel``), so both run the same steps.
"""

from __future__ import annotations

import math

import numpy as np

from ecp210.jit import kernel
from ecp210.sim.exact import advance
from ecp210.sim.sensors import Actuator, Encoder, actuate, delayed, sense

T, X1, V1, X2, V2 = range(5)
"""The plant's state vector: time (s), cart 1 position (m) and velocity (m/s), cart 2's."""
STATE_SIZE = 5
CPM1, CPM2, NPC, LIMIT, QUANTUM, TOP = range(6)
"""The rig's scales: the encoders' counts per metre, the box's newtons per DAC count, the
actuator's force limit (N), DAC quantum (N, 0: none) and largest level (counts)."""
RIG_SIZE = 6


def rig_vector(encoder: Encoder, actuator: Actuator, newtons_per_count: float) -> np.ndarray:
    """The scales of a rig with these sensors and actuator, its box taking ``newtons_per_count``
    N a DAC count (layout :data:`CPM1` ... :data:`TOP`)."""
    return np.array([encoder.counts_per_m1, encoder.counts_per_m2, newtons_per_count,
                     actuator.limit, actuator.quantum, float(actuator.max_counts)])


@kernel
def run(s: np.ndarray, ring: np.ndarray, n: int, p: np.ndarray, fl: np.ndarray, force: float,
        q: float, end: float, deadline: float) -> tuple[int, int, bool]:
    """Advance the plant state ``s`` in steps of ``q`` (s) up to time ``end`` with ``force``
    (N) held, each step feeling the force :func:`~ecp210.sim.sensors.delayed` lets through
    (``ring``: the delay's forces, ``n`` its steps so far); ``p``, ``fl``: the plant's parameters
    and flow table of ``q``. Stops before a step that starts past ``deadline`` (s). Returns the
    steps taken, how many of them the closed forms of the gap took, and whether it stopped at
    the deadline."""
    e = end + 1e-6 * q
    steps = 0
    closed = 0
    while s[T] + q <= e:
        if s[T] > deadline:
            return steps, closed, True
        felt = delayed(ring, n + steps, force)
        s[X1], s[V1], s[X2], s[V2], c = advance(s[X1], s[V1], s[X2], s[V2], s[T], felt, q,
                                                p, fl)
        s[T] += q
        steps += 1
        closed += c
    return steps, closed, False


@kernel
def tick(s: np.ndarray, ring: np.ndarray, n: int, rig: np.ndarray, p: np.ndarray,
         fl: np.ndarray, counts: float, q: float, end: float, n1: float, n2: float
         ) -> tuple[float, float, int]:
    """One lockstep tick of the rig: the DAC's ``counts`` become the actuator's force, held
    (:func:`run`) until ``end`` (s); then the encoders' counts of the new positions with the
    noise ``n1``, ``n2`` (m). Returns the two counts and the plant steps taken."""
    force = actuate(counts * rig[NPC], rig[LIMIT], rig[QUANTUM], rig[TOP])
    steps, _, _ = run(s, ring, n, p, fl, force, q, end, math.inf)
    c1, c2 = sense(s[X1], s[X2], rig[CPM1], rig[CPM2], n1, n2)
    return c1, c2, steps
