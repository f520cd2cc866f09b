"""Plant (1)-(5) integrated by Moreau–Jean time stepping.

Each substep ``h`` solves the velocity update implicitly with the Coulomb sign taken as the set
``[-1, 1]`` at zero velocity (Filippov / Moreau), so sticking is exact (``v == 0.0`` while the
applied force is within ``Fc``) and the plant never chatters by itself.
"""

from __future__ import annotations

from dataclasses import dataclass

from ecp210.control.model import contact_force, spring_energy
from ecp210.sim.params import PlantSettings


@dataclass
class PlantState:
    """Positions (m), velocities (m/s) and time (s) of both carts."""

    t: float = 0.0
    x1: float = 0.0
    v1: float = 0.0
    x2: float = 0.0
    v2: float = 0.0


def coulomb_update(mv_plus_impulse: float, m: float, h_sigma: float, h_fc: float) -> float:
    """Backward-Euler velocity with set-valued Coulomb friction (4).

    Solves ``(m + h σ) v⁺ = z − h Fc s`` with ``s ∈ Sign(v⁺)``, where ``z = m v + h F``:
    ``v⁺ = 0`` exactly when ``|z| <= h Fc`` (stick), else the slip solution.
    """
    z = mv_plus_impulse
    if -h_fc <= z <= h_fc:
        return 0.0
    return (z - h_fc if z > 0.0 else z + h_fc) / (m + h_sigma)


class Plant:
    """Two carts with a dead-zone spring and viscous + Coulomb friction, model (1)-(5)."""

    def __init__(self, settings: PlantSettings) -> None:
        self.settings = settings
        self.state = PlantState()
        self.reset()

    def reset(self) -> None:
        """Back to the configured initial state at t = 0."""
        s = self.settings
        self.state = PlantState(0.0, s.x1_0, s.v1_0, s.x2_0, s.v2_0)

    def step(self, u: float, dt: float) -> None:
        """Advance by ``dt`` with the force ``u`` (N) held, in substeps of ``settings.substep``."""
        p = self.settings
        n = max(1, round(dt / p.substep))
        h = dt / n
        st = self.state
        t, x1, v1, x2, v2 = st.t, st.x1, st.v1, st.x2, st.v2
        k, c, m1, m2 = p.k, p.c, p.m1, p.m2
        hs1, hs2, hf1, hf2 = h * p.sigma01, h * p.sigma02, h * p.fc1, h * p.fc2
        w1, w2 = p.w1, p.w2
        for i in range(n):
            ti = t + i * h
            f = contact_force(x1, x2, k, c)
            v1 = coulomb_update(m1 * v1 + h * (u + w1(ti) - f), m1, hs1, hf1)
            v2 = coulomb_update(m2 * v2 + h * (f + w2(ti)), m2, hs2, hf2)
            x1 += h * v1
            x2 += h * v2
        st.t, st.x1, st.v1, st.x2, st.v2 = t + dt, x1, v1, x2, v2

    def energy(self) -> float:
        """Kinetic plus spring energy (J)."""
        p, st = self.settings, self.state
        return (0.5 * p.m1 * st.v1 ** 2 + 0.5 * p.m2 * st.v2 ** 2
                + spring_energy(st.x1, st.x2, p.k, p.c))
