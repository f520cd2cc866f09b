"""Plant (1)-(5) of a single run: its state, and one compiled kernel step a period.

The step is :func:`ecp210.sim.exact.advance`, the very kernel the sweep's compiled loop runs
for every scenario: the event-driven exact path (default) or Moreau–Jean substeps of
``settings.substep`` (:mod:`ecp210.sim.moreau`), the command held (zero-order hold). The
Coulomb friction (4) is set-valued, so sticking is exact (``v == 0.0`` while the applied force
is within ``Fc``) and the plant never chatters by itself.
"""

from __future__ import annotations

import math

import numpy as np

from ecp210.control.model import spring_energy
from ecp210.sim.params import flows, pack
from ecp210.sim.rig import V1, V2, X1, X2, T, run
from ecp210.sim.settings import PlantSettings

_NO_FLOWS = np.zeros((27, 4, 11))
"""The flow table of the substep integrator (which has none)."""
_NO_DELAY = np.zeros(0)
"""The ring of no actuation delay."""


class _Component:
    """One entry of :class:`PlantState`'s vector, as a float attribute."""

    def __init__(self, i: int) -> None:
        self.i = i

    def __get__(self, state: PlantState, owner: type | None = None) -> float:
        return float(state.vector[self.i])

    def __set__(self, state: PlantState, value: float) -> None:
        state.vector[self.i] = value


class PlantState:
    """Positions (m), velocities (m/s) and time (s) of both carts: views of the state vector
    :attr:`vector` (layout :data:`ecp210.sim.rig.T` ... :data:`~ecp210.sim.rig.V2`)."""

    __slots__ = ("vector",)
    t = _Component(T)
    x1 = _Component(X1)
    v1 = _Component(V1)
    x2 = _Component(X2)
    v2 = _Component(V2)

    def __init__(self, t: float = 0.0, x1: float = 0.0, v1: float = 0.0, x2: float = 0.0,
                 v2: float = 0.0) -> None:
        self.vector = np.array([t, x1, v1, x2, v2])

    def __repr__(self) -> str:
        return (f"PlantState(t={self.t!r}, x1={self.x1!r}, v1={self.v1!r}, x2={self.x2!r}, "
                f"v2={self.v2!r})")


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
            # and the kernel loaded (or compiled) now, not at the first step
            run(self.state.vector.copy(), _NO_DELAY, 0, self.params, fl, 0.0, dt, 0.0, -1.0)
        return fl

    def step(self, u: float, dt: float) -> None:
        """Advance by ``dt`` (s) with the force ``u`` (N) held."""
        if not (math.isfinite(u) and math.isfinite(dt) and dt > 0.0):
            check_step(u, dt)
        fl = self._flows.get(dt)
        if fl is None:
            fl = self.prepare(dt)
        v = self.state.vector
        self.closed += run(v, _NO_DELAY, 0, self.params, fl, u, dt, v[T] + dt, math.inf)[1]

    def hold(self, force: float, q: float, end: float, ring: np.ndarray, n: int,
             deadline: float = math.inf) -> tuple[int, bool]:
        """Advance in steps of ``q`` (s) up to time ``end`` with ``force`` (N) held through the
        actuation delay ``ring`` (``n`` its steps so far), stopping before a step that starts
        past ``deadline`` (:func:`ecp210.sim.rig.run`). Returns the steps taken and whether
        it stopped at the deadline."""
        fl = self._flows.get(q)
        if fl is None:
            fl = self.prepare(q)
        steps, closed, stopped = run(self.state.vector, ring, n, self.params, fl, force, q, end,
                                     deadline)
        self.closed += closed
        return steps, stopped

    def energy(self) -> float:
        """Kinetic plus spring energy (J)."""
        p, st = self.settings, self.state
        return (0.5 * p.m1 * st.v1 ** 2 + 0.5 * p.m2 * st.v2 ** 2
                + spring_energy(st.x1, st.x2, p.k, p.c))
