"""A law of a lab's own, in one module: ``p2``, a proportional law on the cart-2 error
``u = clip(kp (x2d − x2), ±umax)`` after the warm-up, declared by :data:`LAW`, with settings
of its own (``[controller.options] kp``, ``umax``: :class:`P2Settings`).

tests/test_registry.py registers it with ``register(LAW)`` and as an entry point of the group
``ecp210.controller`` (``p2 = plugin_law:LAW``) of a package made on the fly.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ecp210.control.reference import Reference
from ecp210.control.registry import Knob, Law
from ecp210.sample import Output, Sample
from ecp210.settings import Settings, param, positive


@dataclass(frozen=True)
class P2Settings(Settings):
    """``[controller.options]`` of ``p2``."""

    kp: float = param(200.0, positive(), "gain on the cart-2 error x2d − x2", "N/m")
    umax: float = param(5.0, positive(), "output limit", "N")


class P2:
    """The controller: the setpoint of ``reference`` (its live holds), a gain and a limit."""

    fields = ("x2d", "e2", "u_p")

    def __init__(self, name: str, controller: Any, reference: Reference) -> None:
        self.name = name
        self.reference = reference
        own = LAW.options_of(controller)
        self.kp, self.umax, self.warmup = own.kp, own.umax, controller.warmup

    def reset(self, sample: Sample) -> None:
        pass

    def prepare(self, controller: Any, x2d: float | None = None) -> Callable[[float], None]:
        own = LAW.options_of(controller)
        kp, umax = own.kp, own.umax

        def apply(t: float) -> None:
            if x2d is not None:
                self.reference.hold(t, x2d)
            self.kp, self.umax = kp, umax

        return apply

    def step(self, t: float, sample: Sample) -> Output:
        x2d = self.reference.at(t).x2d
        e2 = x2d - sample.x2
        u = 0.0 if t < self.warmup else max(-self.umax, min(self.umax, self.kp * e2))
        return Output(u, (x2d, e2, self.kp * e2), math.nan, math.nan)


def build(law: Law, controller: Any, model: Any, observer: Any, hinf: Any, period: float,
          reference: Reference | None) -> P2:
    return P2(law.name, controller,
              reference if reference is not None else Reference.constant(controller.x2d, model))


LAW = Law("p2", "proportional law on the cart-2 error (a test's plug-in)", build,
          (("x2d", "m"), ("e2", "m"), ("u_p", "N")), options=P2Settings,
          live=("options.kp", "options.umax"),
          knobs=(Knob("controller", ("options.kp",), 10.0, 1000.0, True,
                      "gain on x2d − x2 (N/m)"),))
