"""Section ``[plant]``: the simulated (or real) plant, its perturbations, sensors and actuator."""

from __future__ import annotations

from dataclasses import dataclass

from ecp210.control.model import Mechanics
from ecp210.settings import (
    Settings,
    choice,
    integer,
    nonneg,
    param,
    positive,
    real,
)

MAX_DELAY = 0.05
"""Longest actuation delay ``[plant] delay`` takes (s): 50 control periods at 1 kHz."""

MAX_X = 1.0
"""Largest initial position and encoder noise (m): the rig travels ~10 cm; at the finest
resolution (:data:`MAX_CPM`) 1 m is 1e9 counts, inside the 32-bit counters of the box."""

MAX_V = 10.0
"""Largest initial velocity (m/s): ten times ``[safety] v_limit``'s default."""

MAX_CPM = 1e9
"""Finest encoder resolution (counts/m): one count per nanometre."""


@dataclass(frozen=True)
class Perturbation(Settings):
    """A perturbation force w(t) of (1): none, constant, step, sine (e.g. (48)) or pulse (a
    push: ``amplitude`` from ``t0`` for ``duration``)."""

    kind: str = param("none", choice("none", "constant", "step", "sine", "pulse"),
                      "shape of w(t)")
    amplitude: float = param(0.0, real(), "amplitude (constant value, step or pulse height)",
                             "N")
    omega: float = param(1.0, nonneg(), "angular frequency of the sine", "rad/s")
    phase: float = param(0.0, real(), "phase of the sine", "rad")
    t0: float = param(0.0, nonneg(), "time the step (or any kind) switches on", "s")
    duration: float = param(0.05, positive(), "length of a pulse (it ends at t0 + duration)",
                            "s")

    def bound(self) -> float:
        """sup |w(t)|, the M of (7)."""
        return 0.0 if self.kind == "none" else abs(self.amplitude)

    def __call__(self, t: float) -> float:
        """w(t) (N), by the plant's own kernel (:func:`ecp210.sim.wave.wave`)."""
        from ecp210.sim.params import pack_wave
        from ecp210.sim.wave import wave

        return wave(pack_wave(self), 0, t)


@dataclass(frozen=True)
class EncoderSettings(Settings):
    """Quadrature encoders of both carts."""

    counts_per_m1: float = param(226_000.0, real(0.0, MAX_CPM, lo_open=True),
                                 "cart 1 encoder resolution", "counts/m")
    counts_per_m2: float = param(226_000.0, real(0.0, MAX_CPM, lo_open=True),
                                 "cart 2 encoder resolution", "counts/m")
    noise: float = param(0.0, real(0.0, MAX_X), "standard deviation of added Gaussian noise",
                         "m")
    seed: int = param(0, integer(0), "seed of the noise generator")


@dataclass(frozen=True)
class ActuatorSettings(Settings):
    """Servo amplifier and DAC."""

    force_limit: float = param(20.0, positive(), "amplifier saturation", "N")
    newtons_per_count: float = param(0.0, nonneg(), "DAC quantum; 0 disables quantisation", "N")


@dataclass(frozen=True)
class PlantSettings(Mechanics):
    """The plant that moves: Table 1 by default; may differ from ``[model]`` on purpose."""

    integrator: str = param(
        "exact", choice("exact", "substep"),
        "exact: event-driven per-mode exact propagation (fast); substep: the Moreau–Jean "
        "reference stepper with steps of `substep` (also the exact path's fallback)")
    substep: float = param(1e-5, real(1e-7, 1e-3), "integrator substep inside a period", "s")
    x1_0: float = param(0.0, real(-MAX_X, MAX_X), "initial cart 1 position", "m")
    x2_0: float = param(0.0, real(-MAX_X, MAX_X), "initial cart 2 position", "m")
    v1_0: float = param(0.0, real(-MAX_V, MAX_V), "initial cart 1 velocity", "m/s")
    v2_0: float = param(0.0, real(-MAX_V, MAX_V), "initial cart 2 velocity", "m/s")
    w1: Perturbation = Perturbation()
    w2: Perturbation = Perturbation()
    encoder: EncoderSettings = EncoderSettings()
    actuator: ActuatorSettings = ActuatorSettings()
    delay: float = param(
        0.0, real(0.0, MAX_DELAY),
        "actuation (transport) delay: the force written is felt this much later, in whole "
        "plant steps (nearest; a control period in lockstep, 0.1 ms in real time), 0 N before",
        "s")

    def mechanics(self) -> Mechanics:
        """Just the parameters of model (1)-(5)."""
        return Mechanics(m1=self.m1, m2=self.m2, c=self.c, sigma01=self.sigma01,
                         sigma02=self.sigma02, fc1=self.fc1, fc2=self.fc2, k=self.k)
