"""The built-in control laws, each declared once (:class:`~ecp210.control.registry.Law`).

What each law reads, logs, takes live and lets ``ecp210 tune`` search is here and nowhere
else; the classes that run them are in :mod:`ecp210.control.controllers`, the compiled steps
in :mod:`ecp210.control.kernel`. A law of a lab's own is one module like this one with a
:class:`~ecp210.control.registry.Law` and one registration (an entry point of the group
``ecp210.controller``, or :func:`~ecp210.control.registry.register`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ecp210.control.layout import (
    PD_FIELDS,
    PI_FIELDS,
    PID_LAW,
    SLIDING_FIELDS,
    SLIDING_LAW,
    STATE_FIELDS,
)
from ecp210.control.registry import Knob, Law, register

if TYPE_CHECKING:
    from ecp210.control.model import Mechanics
    from ecp210.control.settings import ControllerSettings
    from ecp210.sample import Controller

UNITS = {"x1d": "m", "x2d": "m", "q1": "m", "q2": "m/s", "q3": "m", "q4": "m/s",
         "qhat1": "m", "qhat2": "m/s", "qhat3": "m", "qhat4": "m/s", "s": "", "n_s": "",
         "uinf": "m/s²", "warmup": "", "ehat1": "m", "ehat2": "m/s", "ehat3": "m",
         "ehat4": "m/s", "z": "m s"}
"""Units of the signals (the terms u_*: N; s of (14) adds positions and velocities, as the
paper writes it; N(s) and the warm-up flag: none)."""


def signals(fields: tuple[str, ...]) -> tuple[tuple[str, str], ...]:
    """``fields`` with their units (:data:`UNITS`; a force term ``u_*``: N)."""
    return tuple((f, "N" if f.startswith("u_") else UNITS[f]) for f in fields)


REACHING_KNOBS = (
    Knob("controller", ("beta",), 0.2, 3.0, True, "discontinuous gain β of (15) (m/s²)"),
    Knob("controller", ("delta0",), 0.02, 1.0, True, "reaching law δ0 of (16)"),
    Knob("controller", ("alpha",), 1.0, 1e7, True, "reaching law α of (16)"),
    Knob("controller", ("p",), 1.0, 4.0, False, "reaching law exponent p of (16)"),
)
OBSERVER_KNOBS = (
    Knob("observer", ("k1", "k5"), 0.5, 50.0, True, "observer (44) k1 = k5"),
    Knob("observer", ("k2", "k6"), 1.0, 200.0, True, "observer (44) k2 = k6"),
    Knob("observer", ("k3", "k7"), 0.5, 50.0, True, "observer (44) k3 = k7"),
    Knob("observer", ("k4", "k8"), 1.0, 1000.0, True, "observer (44) k4 = k8"),
)
HINF_KNOBS = (
    Knob("hinf", ("K1",), 10.0, 1000.0, True, "u∞ gain on q1, P[0][0] of (42)"),
    Knob("hinf", ("K2",), 1.0, 100.0, True, "u∞ gain on q2, P[0][1] of (42)"),
    Knob("controller", ("ki3",), 0.0, 500.0, False, "integral gain on q3 (1/s³)"),
    Knob("controller", ("i3_zone",), 5e-4, 1e-2, True, "|q3| below which ki3 integrates (m)"),
    Knob("controller", ("i3_vmax",), 1e-3, 5e-2, True, "|q̂4| below which ki3 integrates (m/s)"),
)
PD1_KNOBS = (
    Knob("controller", ("pd1_kp",), 50.0, 3000.0, True, "gain on x1d − x1 (N/m)"),
    Knob("controller", ("pd1_kd",), 1.0, 200.0, True, "gain on q̂2 (N s/m)"),
)
REACHING = ("beta", "lam", "delta0", "alpha", "p")
I3 = ("ki3", "i3_zone", "i3_vmax")
SLIDING_SETTINGS = ("s0", "w1_bound", "sliding_check")


def _sliding_design(c: ControllerSettings, m: Mechanics) -> str:
    """(18) for the model: '' when it holds."""
    from ecp210.control.reaching import sliding_condition

    cond = sliding_condition(beta=c.beta, delta0=c.delta0, fc1=m.fc1, m1=m.m1,
                             w1_bound=c.w1_bound)
    return "" if cond.holds else (f"violates the sliding condition (18): beta must exceed "
                                  f"(Fc1 + M)/m1 = {cond.bound:.4g} m/s²")


def _sliding(sliding: bool, stage: bool) -> Any:
    def build(law: Law, c: Any, model: Any, observer: Any, hinf: Any, period: float,
              reference: Any) -> Controller:
        from ecp210.control.controllers import SlidingModeController

        return SlidingModeController(law.name, c, model, observer, hinf, period, reference,
                                     sliding=sliding, stage=stage)

    return build


def _pid(gains: tuple[str, str, str, str], cart1: bool) -> Any:
    """A PI / PD / PID law of the ``[controller]`` keys ``gains`` (kp, ki, kd, output limit;
    ``""``: no such term) on cart 1 (``cart1``) or cart 2."""

    def build(law: Law, c: Any, model: Any, observer: Any, hinf: Any, period: float,
              reference: Any) -> Controller:
        from ecp210.control.controllers import PIDController

        return PIDController(law.name, c, model, observer, period, reference, gains=gains,
                             cart1=cart1)

    return build


def _pid_law(name: str, doc: str, gains: tuple[str, str, str, str], cart1: bool,
             knobs: tuple[Knob, ...]) -> Law:
    """A law of the PID kernel: its settings and live keys are its gains (kp, kd, ki, the
    output limit), its signals those of a PI or, with a kd, of a PD."""
    kp, ki, kd, umax = gains
    keys = tuple(k for k in (kp, kd, ki, umax) if k)
    return Law(name, doc, _pid(gains, cart1), signals(PD_FIELDS if kd else PI_FIELDS), keys,
               keys, knobs, PID_LAW)


def _state_feedback(law: Law, c: Any, model: Any, observer: Any, hinf: Any, period: float,
                    reference: Any) -> Controller:
    from ecp210.control.controllers import StateFeedbackController

    return StateFeedbackController(law.name, c, model, observer, period, reference)


SLIDING = signals(SLIDING_FIELDS)
LAWS = (
    Law("smc-hinf", "the paper: observer (44), surface (14), law (15) with reaching law (16) "
        "and the H∞ stage u∞ = −g2ᵀ P q (42)", _sliding(True, True), SLIDING,
        (*REACHING, *I3, *SLIDING_SETTINGS), (*REACHING, *I3),
        (*REACHING_KNOBS, *OBSERVER_KNOBS, *HINF_KNOBS), SLIDING_LAW, _sliding_design,
        hinf_keys=I3),
    Law("hinf", "law (15) without the λ and discontinuous terms, u∞ kept (our stand-in for "
        "the H∞ controller of §6.1)", _sliding(False, True), SLIDING, (*I3, "s0"), I3,
        (*OBSERVER_KNOBS, *HINF_KNOBS), SLIDING_LAW, hinf_keys=I3),
    Law("smc", "law (15) with u∞ ≡ 0 (the plain sliding-mode controller of §3.3)",
        _sliding(True, False), SLIDING, (*REACHING, *SLIDING_SETTINGS), REACHING,
        (*REACHING_KNOBS, *OBSERVER_KNOBS), SLIDING_LAW, _sliding_design),
    _pid_law("pi", "PI on the cart-2 error x2d − x2 with output limit and anti-windup (the "
             "classical baseline)", ("pi_kp", "pi_ki", "", "pi_umax"), False,
             (Knob("controller", ("pi_kp",), 10.0, 1000.0, True, "PI gain on x2d − x2 (N/m)"),
              Knob("controller", ("pi_ki",), 5.0, 1000.0, True, "PI integral gain (N/(m s))"))),
    _pid_law("pd1", "collocated PD on cart 1 to x1d of (9)/(10)",
             ("pd1_kp", "", "pd1_kd", "pd_umax"), True, PD1_KNOBS),
    _pid_law("pid1", "collocated PID on cart 1 to x1d of (9)/(10)",
             ("pd1_kp", "pid1_ki", "pd1_kd", "pd_umax"), True,
             (*PD1_KNOBS, Knob("controller", ("pid1_ki",), 10.0, 3000.0, True,
                               "integral gain on x1d − x1 (N/(m s))"))),
    _pid_law("pd2", "non-collocated PD on cart 2 to x2d", ("pd2_kp", "", "pd2_kd", "pd_umax"),
             False,
             (Knob("controller", ("pd2_kp",), 10.0, 1000.0, True, "PD gain on x2d − x2 (N/m)"),
              Knob("controller", ("pd2_kd",), 0.5, 50.0, True, "PD gain on q̂4 (N s/m)"))),
    Law("place", "full-state feedback u = −K [ê, ∫q3] by pole placement on the engaged-spring "
        "linearisation (control/statefb.py)", _state_feedback, signals(STATE_FIELDS),
        ("place_poles", "sf_estimator", "observer_poles", "kf_force", "kf_position",
         "sf_umax"), ("place_poles", "sf_umax"),
        tuple(Knob("controller", ("place_poles",), lo, hi, True,
                   f"closed-loop pole {i + 1} (rad/s)", index=i)
              for i, (lo, hi) in enumerate(((-2.0, -30.0), (-3.0, -40.0), (-4.0, -50.0),
                                            (-6.0, -80.0), (-8.0, -100.0))))),
    Law("lqr", "full-state feedback u = −K [ê, ∫q3] by LQR on the engaged-spring "
        "linearisation (control/statefb.py)", _state_feedback, signals(STATE_FIELDS),
        ("lqr_q", "lqr_r", "sf_estimator", "observer_poles", "kf_force", "kf_position",
         "sf_umax"), ("lqr_q", "lqr_r", "sf_umax"),
        (Knob("controller", ("lqr_q",), 0.0, 1e5, False, "weight on (x1 − x1d)² (1/m²)",
              index=0),
         Knob("controller", ("lqr_q",), 0.0, 1e3, False, "weight on ẋ1² (s²/m²)", index=1),
         Knob("controller", ("lqr_q",), 1e3, 1e7, True, "weight on (x2 − x2d)² (1/m²)",
              index=2),
         Knob("controller", ("lqr_q",), 0.0, 1e3, False, "weight on ẋ2² (s²/m²)", index=3),
         Knob("controller", ("lqr_q",), 1e4, 1e8, True, "weight on (∫q3)² (1/(m s)²)",
              index=4),
         Knob("controller", ("lqr_r",), 0.1, 10.0, True, "weight on u² (1/N²)"))),
)
"""The built-in laws, in the order the CLI lists them."""
for _law in LAWS:
    register(_law)
