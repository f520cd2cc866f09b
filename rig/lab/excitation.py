"""The identification experiment: a designed excitation of the free rig under a gentle PD.

The ECP manual identifies the rig cart by cart, the other clamped, from free oscillations.
Without clamps (the SIL plant has none, and a clamped test needs a person at the rig) one
experiment excites both carts and the spring at once: cart 1 follows a square wave reference
``±amplitude`` (period ``period``) under a collocated PD ``kp (r − x1) − kd ẋ̂1`` (so the carts
stay inside the travel window: the free rig has no restoring force of its own), plus a
pseudo-random binary force ``±dither`` switched every ``hold`` s (broadband: the coupled mode
near ``√(k (1/m1 + 1/m2))``, and varying sliding speeds that separate viscous from Coulomb
friction). Each reference step drives cart 1 across the backlash gap, so the spring engages in
both directions and releases between: what :mod:`ecp210.rig.lab.identify` needs to see ``k``,
``c`` and the gap's centre. The fit reads the log only (positions, the force written, time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ecp210.errors import ConfigError
from ecp210.rig.config import Config
from ecp210.rig.settings import SafetySettings
from ecp210.sample import Output, Sample
from ecp210.settings import Settings, integer, nonneg, param, positive, real

MARGIN = 1.5
"""The carts must stay inside the travel window with this factor on the reference amplitude
(overshoot, and the gap plus spring deflection between the carts)."""


@dataclass(frozen=True)
class ExcitationSettings(Settings):
    """The identification experiment (the module docstring); CLI options of ``ecp210 identify``."""

    duration: float = param(20.0, real(2.0, 600.0), "length of the experiment", "s")
    amplitude: float = param(0.012, real(0.0, 0.05, lo_open=True),
                             "cart-1 square-wave reference, ±", "m")
    period: float = param(2.0, real(0.2, 60.0), "period of the square wave", "s")
    dither: float = param(1.5, nonneg(), "pseudo-random binary force, ±", "N")
    hold: float = param(0.05, real(0.002, 5.0), "PRBS switching interval", "s")
    kp: float = param(60.0, positive(), "PD stiffness on cart 1", "N/m")
    kd: float = param(4.0, nonneg(), "PD damping on cart 1", "N s/m")
    seed: int = param(0, integer(0), "seed of the PRBS")

    def check(self, safety: SafetySettings) -> None:
        """Refuse (one line) an experiment that would leave the ``[safety]`` window or exceed
        its force limit, before anything moves."""
        reach = MARGIN * self.amplitude
        for cart, lo, hi in ((1, safety.x1_min, safety.x1_max), (2, safety.x2_min, safety.x2_max)):
            if not (lo < -reach and reach < hi):
                raise ConfigError(f"identify: amplitude = {self.amplitude:g} m: cart {cart} would "
                                  f"reach ±{reach:g} m, outside the [safety] window "
                                  f"[{lo:g}, {hi:g}] m")
        peak = self.kp * 2 * self.amplitude + self.dither
        if peak > safety.force_limit:
            raise ConfigError(f"identify: kp * 2 amplitude + dither = {peak:g} N exceeds "
                              f"[safety] force_limit = {safety.force_limit:g} N")


class Excitation:
    """The experiment's controller (:class:`~ecp210.sample.Controller` contract); logs the
    reference ``r`` (m) and the dither ``d`` (N)."""

    name = "identify-excitation"
    fields = ("r", "d")
    FILTER = 0.2
    """Weight of each new difference quotient in the velocity estimate (first-order filter)."""

    def __init__(self, settings: ExcitationSettings) -> None:
        self.s = settings
        rng = np.random.default_rng(settings.seed)
        n = math.ceil(settings.duration / settings.hold) + 2
        self._prbs = rng.choice((-1.0, 1.0), size=n).tolist()
        self._t = 0.0
        self._x = 0.0
        self._v = 0.0

    def reset(self, sample: Sample) -> None:
        self._t, self._x, self._v = sample.t, sample.x1, 0.0

    def step(self, t: float, sample: Sample) -> Output:
        s = self.s
        dt = sample.t - self._t
        if dt > 0.0:
            self._v += self.FILTER * ((sample.x1 - self._x) / dt - self._v)
        self._t, self._x = sample.t, sample.x1
        r = s.amplitude if (t % s.period) < 0.5 * s.period else -s.amplitude
        i = min(int(t / s.hold), len(self._prbs) - 1)
        d = s.dither * self._prbs[i]
        return Output(s.kp * (r - sample.x1) - s.kd * self._v + d, (r, d), self._v)


def run_experiment(cfg: Config, settings: ExcitationSettings, out: str | Path, *,
                   live: Any = None, overwrite: bool = False) -> Any:
    """Run the experiment on ``[driver] url`` of ``cfg`` (the SIL plant or a rig), logged to
    ``out``; returns the :class:`~ecp210.rig.loop.RunResult` (a fault or a signal ends the
    run with 0 N, an event in the log and a non-zero ``exit_code``)."""
    from ecp210.rig.session import build

    settings.check(cfg.safety)
    session = build(cfg, controller=Excitation(settings), out=out, duration=settings.duration,
                    overwrite=overwrite, meta={"label": "identify"})
    return session.run(live=live)
