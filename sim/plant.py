"""Plant (1)-(5) of a single run: its state, and one compiled kernel step a period.

The step is :func:`ecp210.sim.exact.advance`, the very kernel the sweep's compiled loop runs
for every scenario: the event-driven exact path (default) or Moreau–Jean substeps of
``settings.substep`` (:mod:`ecp210.sim.moreau`), the command held (zero-order hold). The
Coulomb friction (4) is set-valued, so sticking is exact (``v == 0.0`` while the applied force
is within ``Fc``) and the plant never chatters by itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ecp210.control.model import spring_energy
from ecp210.sim.exact import advance
from ecp210.sim.params import flows, pack
from ecp210.sim.settings import PlantSettings

_NO_FLOWS = np.zeros((27, 4, 11))
"""The flow table of the substep integrator (which has none)."""


@dataclass
class PlantState:
    """Positions (m), velocities (m/s) and time (s) of both carts."""

    t: float = 0.0
    x1: float = 0.0
    v1: float = 0.0
    x2: float = 0.0
    v2: float = 0.0


def check_step(u: float, dt: float) -> None:
    """Reject a non-finite force or a non-positive / non-finite period (one line)."""
    if not math.isfinite(u):
        raise ValueError(f"plant step: force u = {u!r} must be a finite number (N)")
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"plant step: dt = {dt!r} must be a finite number > 0 (s)")


class Plant:
    """Two carts with a dead-zone spring and viscous + Coulomb friction, model (1)-(5)."""

    def __init__(self, settings: PlantSettings) -> None:
        self.settings = settings
        self.params = pack(settings)
        """The parameter vector the kernel takes (:mod:`ecp210.sim.params`)."""
        self.state = PlantState()
        self.closed = 0
        """Periods the closed forms of the backlash gap took (:mod:`ecp210.sim.gap`)."""
        self._flows: dict[float, np.ndarray] = {}
        self.reset()

    def reset(self) -> None:
        """Back to the configured initial state at t = 0."""
        s = self.settings
        self.state = PlantState(0.0, s.x1_0, s.v1_0, s.x2_0, s.v2_0)

    def prepare(self, dt: float) -> np.ndarray:
        """Do the one-time work of steps of ``dt`` (s) now: the flow of every mode of the exact
        path (about 1 ms). The first :meth:`step` does it for its own ``dt`` (a driver's first
        step is at open, at rest), so the first step that moves the carts costs no more than
        any other and cannot trip a real-time watchdog; call it for other periods."""
        check_step(0.0, dt)
        fl = self._flows.get(dt)
        if fl is None:
            exact = self.settings.integrator == "exact"
            fl = self._flows[dt] = flows(self.params, dt) if exact else _NO_FLOWS
            st = self.state  # and the kernel loaded (or compiled) now, not at the first step
            advance(st.x1, st.v1, st.x2, st.v2, st.t, 0.0, dt, self.params, fl)
        return fl

    def step(self, u: float, dt: float) -> None:
        """Advance by ``dt`` (s) with the force ``u`` (N) held."""
        if not (math.isfinite(u) and math.isfinite(dt) and dt > 0.0):
            check_step(u, dt)
        fl = self._flows.get(dt)
        if fl is None:
            fl = self.prepare(dt)
        st = self.state
        st.x1, st.v1, st.x2, st.v2, closed = advance(st.x1, st.v1, st.x2, st.v2, st.t, u, dt,
                                                     self.params, fl)
        self.closed += closed
        st.t += dt

    def energy(self) -> float:
        """Kinetic plus spring energy (J)."""
        p, st = self.settings, self.state
        return (0.5 * p.m1 * st.v1 ** 2 + 0.5 * p.m2 * st.v2 ** 2
                + spring_energy(st.x1, st.x2, p.k, p.c))
