"""The controllers behind the :class:`~ecp210.sample.Controller` protocol.

- ``smc-hinf``: the paper: observer (44), surface (14), law (15) with reaching law (16) and the
  H∞ stage u∞ = −g2ᵀ P q (42).
- ``hinf``: law (15) without the λ and discontinuous terms, u∞ kept. Our stand-in for the H∞
  controller of §6.1 (Rascón et al. 2016, whose gains and velocity filter the paper does not
  give); it shows what the sliding-mode terms add.
- ``smc``: law (15) with u∞ ≡ 0 (the plain sliding-mode controller of §3.3).
- ``pi``: PI on the cart-2 error with output limit and anti-windup, the classical baseline.
- ``pd1`` / ``pid1``: collocated PD / PID on cart 1 to x1d of (9)/(10) (cart 2 is pushed there
  through the engaged spring); ``pd2``: non-collocated PD on cart 2. The derivative acts on the
  observed velocity (q̂2 or q̂4 of (44)), the output is limited to ``pd_umax``.
- ``place`` / ``lqr``: full-state feedback u = −K ê on the engaged-spring linearisation
  (control/statefb.py), ê from a Luenberger observer or a Kalman filter on both encoders.

Every controller runs the observer (44) and holds 0 N for ``controller.warmup`` seconds while it
converges (§5: "the controller will be activated after the settling-time of the observer");
the surface integrals start at the activation tick (the first tick at or after ``warmup``).
u∞ uses the measured q1, q3 and the observed q̂2, q̂4 (§6.1: the observed velocities "were used
as feedback in the controller"). Beyond the paper, ``controller.ki3 > 0`` adds integral action on
q3 to u∞ (``−ki3 ∫ q3 dt`` while ``|q3| < i3_zone`` and ``|q̂4| < i3_vmax``;
configs/robust.toml); 0 is the paper's (42).

Each law is declared once, with its settings, signals, live keys, knobs and kernel, in
:mod:`ecp210.control.laws` (the registry, :mod:`ecp210.control.registry`); the classes here
are what those declarations build.

Live changes (docs/live.md): :meth:`prepare` builds, on the caller's thread, the change to new
settings of the law's live gains (``Law.live``) and the setpoint; the loop calls what it returns at
a tick boundary. A new setpoint is a hold of the reference (``Reference.hold``), taken as a
step of a profile: the observer's (and estimator's) coordinates q = x − xd (8) move with it,
the integrators keep their state.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from ecp210.control import kernel
from ecp210.control.checks import require
from ecp210.control.hinf import HinfDesign, hinf_from_settings
from ecp210.control.layout import (
    COMMON_FIELDS,
    PD_FIELDS,
    PI_FIELDS,
    PID_LAW,
    SIG_Q2,
    SIG_Q4,
    SIGNALS,
    SLIDING_FIELDS,
    SLIDING_LAW,
    STATE_FIELDS,
)
from ecp210.control.model import Mechanics
from ecp210.control.observer import Observer, ObserverConditions
from ecp210.control.pi import PI
from ecp210.control.reaching import SlidingCondition, sliding_condition
from ecp210.control.reference import Reference, Setpoint
from ecp210.control.registry import law as law_named
from ecp210.control.settings import ControllerSettings, HinfSettings, ObserverSettings
from ecp210.control.smc import SlidingLaw
from ecp210.control.statefb import Estimator, StateFeedbackDesign, state_feedback_design
from ecp210.control.surface import SlidingSurface
from ecp210.sample import Controller, Output, Sample
from ecp210.settings import positive

__all__ = ("COMMON_FIELDS", "PD_FIELDS", "PI_FIELDS", "SLIDING_FIELDS", "STATE_FIELDS",
           "ControllerBase", "make_controller")

class Design(NamedTuple):
    """What was checked when the controller was built (printed by ``ecp210 synth``)."""

    observer: ObserverConditions
    hinf: HinfDesign | None
    sliding: SlidingCondition | None


class ControllerBase:
    """Observer, setpoints, elapsed time and warm-up shared by every controller, on the
    kernel's state and parameter vectors (:mod:`ecp210.control.kernel` layout).

    The setpoint is ``reference.at(t)`` of each tick (control/reference.py; default the
    constant ``controller.x2d``). When it is a new setpoint, the kernel's
    :func:`~ecp210.control.kernel.retarget` takes it: the estimators are re-expressed in the
    new coordinates (8) (the carts' estimates do not jump), the laws act on the new errors and,
    with a moving setpoint, on its velocity and acceleration.

    Integrators (observer, surface, PI) advance at each tick by the time elapsed since the
    previous tick, ``t − t_prev``: the period in lockstep, more after a skipped tick; with
    ``controller.timebase = "rig"`` by the measured sampling period instead, the difference of
    the samples' time stamps ``sample.t``. A time that does not advance or jumps by more than
    ``MAX_GAP`` periods counts as one period. The warm-up runs on tick time.
    """

    MAX_GAP = 10
    name: str
    fields: tuple[str, ...]

    def __init__(self, name: str, controller: ControllerSettings, model: Mechanics,
                 observer: ObserverSettings, period: float,
                 reference: Reference | None = None) -> None:
        self.name = name
        self.model = model
        self.reference = (Reference.constant(controller.x2d, model) if reference is None
                          else reference)
        self.sp = sp = self.reference.at(0.0)
        self.observer = Observer(model, observer, x1d=sp.x1d, x2d=sp.x2d)
        self.period = float(period)
        self.max_gap = self.MAX_GAP * self.period
        self.warmup = controller.warmup
        self.rig_time = controller.timebase == "rig"
        self.params = np.zeros(kernel.PARAMS)
        """The kernel's parameters: the observer's (a view: :attr:`observer` ``.op``), the
        setpoint's and the time base here, the law's filled in by each controller."""
        self.params[:kernel.OBS_PARAMS] = self.observer.op
        self.observer.op = self.params[:kernel.OBS_PARAMS]
        self.params[[kernel.PERIOD, kernel.MAX_GAP, kernel.WARMUP, kernel.RIG_TIME,
                     kernel.SIDE_BAND, kernel.SIDE_VMAX, kernel.SIDE_RATE]] = (
            self.period, self.max_gap, self.warmup, self.rig_time,
            controller.side_band if controller.geometry == "state" else math.inf,
            controller.side_vmax, controller.side_rate)
        self.state = np.zeros(kernel.STATE)
        """The kernel's state; the observer's estimate is a view of its first entries."""
        self.observer.ob = self.state[:kernel.OBS_STATE]
        kernel.retarget(self.state, self.params, sp.x1d, sp.x2d, sp.v, sp.a)
        self._sig = np.zeros(SIGNALS)

    x1d = property(lambda self: float(self.params[kernel.X1D]),
                   doc="x1d (m) of this tick: the reference's, on the side the state chose "
                       "(:func:`~ecp210.control.kernel.choose_side`)")
    x2d = property(lambda self: float(self.params[kernel.X2D]), doc="x2d (m) of this tick")
    v = property(lambda self: self.sp.v, doc="the setpoint's velocity (m/s)")
    a = property(lambda self: self.sp.a, doc="the setpoint's acceleration (m/s²)")

    def _load(self, law: bool = True) -> None:
        """Run one tick and a retarget on scratch copies: the kernels are loaded (or compiled)
        at construction, never by a run's first tick (a real-time watchdog is running then);
        ``law``: the controller's law is a kernel too."""
        st, prm, sp = self.state.copy(), self.params.copy(), self.sp
        kernel.controller_reset(st, prm, sp.x1d, sp.x2d)
        kernel.retarget(st, prm, sp.x1d, sp.x2d, sp.v, sp.a)
        if law:
            kernel.controller_step(st, prm, 0.0, sp.x1d, sp.x2d, 0.0, self._sig.copy())
        kernel.tick(st, prm, self.period, sp.x1d, sp.x2d, self.period)

    def reset(self, sample: Sample) -> None:
        """Observer start from this sample; integrators and warm-up restart at the next step."""
        self.retarget(self.reference.at(0.0))
        kernel.controller_reset(self.state, self.params, sample.x1, sample.x2)

    def prepare(self, controller: ControllerSettings,
                x2d: float | None = None) -> Callable[[float], None]:
        """The change to ``controller``'s setpoint and live gains (``Law.live``), built now; the
        loop applies it at a tick boundary by calling the result with the tick's time."""
        return self._setpoint(x2d)

    def _setpoint(self, x2d: float | None) -> Callable[[float], None]:
        """``x2d`` (m; None: the setpoint stays) held from the tick the change is applied at
        (:meth:`Reference.hold`), the estimators retargeted to it at once."""

        def apply(t: float) -> None:
            if x2d is not None:
                self.reference.hold(t, x2d)
                self.retarget(self.reference.at(t))

        return apply

    def _follow(self, t: float) -> None:
        """Take this tick's setpoint when the reference gives a new one (cheap otherwise)."""
        sp = self.reference.at(t)
        if sp is not self.sp:
            self.retarget(sp)

    def _observe(self, t: float, sample: Sample) -> tuple[float, float, float]:
        """q1, q3 of this sample and the time since the previous tick (on the timebase);
        advances the observer over that interval (the first step after reset starts the
        warm-up clock instead): :func:`ecp210.control.kernel.tick`, which may move cart 1's
        side (the caller follows the reference first)."""
        return kernel.tick(self.state, self.params, t, sample.x1, sample.x2, sample.t)

    def retarget(self, sp: Setpoint) -> None:
        """Take the setpoint ``sp`` (the observer re-expressed in its coordinates, the law's
        feed-forward set: :func:`ecp210.control.kernel.retarget`)."""
        self.sp = sp
        kernel.retarget(self.state, self.params, sp.x1d, sp.x2d, sp.v, sp.a)


class SlidingModeController(ControllerBase):
    """``smc-hinf``, ``hinf`` and ``smc``: observer (44), surface (14), law (15), u∞ (42), one
    call a tick of the kernel :func:`ecp210.control.kernel.sliding_step` (the sweep's compiled
    loop runs the same on :attr:`params` and a copy of the initial :attr:`state`).
    ``sliding``: the λ and discontinuous terms of (15) (``hinf``: without); ``stage``: u∞ of
    (42) and the q3 integral (``smc``: u∞ ≡ 0)."""

    fields = SLIDING_FIELDS

    def __init__(self, name: str, controller: ControllerSettings, model: Mechanics,
                 observer: ObserverSettings, hinf: HinfSettings, period: float,
                 reference: Reference | None = None, *, sliding: bool = True,
                 stage: bool = True) -> None:
        super().__init__(name, controller, model, observer, period, reference)
        c = controller
        self.sliding = sliding
        self.law = SlidingLaw(model, beta=c.beta, lam=c.lam, delta0=c.delta0, alpha=c.alpha,
                              p=c.p, sliding=sliding)
        surface = SlidingSurface(s0=c.s0)
        hd = hinf_from_settings(model, hinf)
        gain = hd.K if stage else (0.0, 0.0, 0.0, 0.0)
        self.with_i3 = stage and hinf.enabled
        self.design = Design(self.observer.conditions, hd, sliding_condition(
            beta=c.beta, delta0=c.delta0, fc1=model.fc1, m1=model.m1, w1_bound=c.w1_bound))
        prm = self._gains(self.law, c, self.params)
        prm[kernel.G1:kernel.G1 + 4] = gain
        prm[[kernel.S0_LITERAL, kernel.LAW]] = (surface.s0 == "paper-literal",
                                                SLIDING_LAW)
        self._load()

    def _gains(self, law: SlidingLaw, c: ControllerSettings, prm: np.ndarray) -> np.ndarray:
        """``prm`` with the law's entries and the integral on q3 of ``c`` written."""
        law.fill(prm)
        prm[[kernel.KI3, kernel.I3_ZONE, kernel.I3_VMAX]] = (
            c.ki3 if self.with_i3 else 0.0, c.i3_zone, c.i3_vmax)
        return prm

    def prepare(self, controller: ControllerSettings,
                x2d: float | None = None) -> Callable[[float], None]:
        c = controller
        law = SlidingLaw(self.model, beta=c.beta, lam=c.lam, delta0=c.delta0, alpha=c.alpha,
                         p=c.p, sliding=self.sliding)
        gains = np.array(kernel.SLIDING_GAINS)
        values = self._gains(law, c, self.params.copy())[gains]
        setpoint = self._setpoint(x2d)

        def apply(t: float) -> None:
            setpoint(t)
            self.law = law
            self.params[gains] = values

        return apply

    def step(self, t: float, sample: Sample) -> Output:
        """One tick of (44), (14), (42), (16) and (15)."""
        self._follow(t)
        sig = self._sig
        u = kernel.controller_step(self.state, self.params, t, sample.x1, sample.x2, sample.t,
                                   sig)
        v = self.sp.v
        return Output(u, tuple(sig.tolist()), sig[SIG_Q2] + v, sig[SIG_Q4] + v)


class PIDController(ControllerBase):
    """``pi`` (PI on the cart-2 error), ``pd1`` / ``pid1`` (collocated, cart 1 to x1d) and
    ``pd2`` (non-collocated, cart 2 to x2d): ``u = kp e + ki ∫ e dt − kd v̂`` with v̂ the
    observed velocity of that cart (q̂2 or q̂4 of (44)), limited with the PI's anti-windup.
    The observer runs for that derivative and the logged q̂ only. One call a tick of the
    kernel :func:`ecp210.control.kernel.pid_step` (the sweep's compiled loop runs the same).
    ``gains``: the ``[controller]`` keys of its kp, ki, kd and output limit (``""``: the term
    is absent); ``cart1``: the controlled cart is cart 1."""

    def __init__(self, name: str, controller: ControllerSettings, model: Mechanics,
                 observer: ObserverSettings, period: float,
                 reference: Reference | None = None, *, gains: tuple[str, str, str, str],
                 cart1: bool) -> None:
        super().__init__(name, controller, model, observer, period, reference)
        self.keys = gains
        with_d = bool(gains[2])
        self.fields = PD_FIELDS if with_d else PI_FIELDS
        self.design = Design(self.observer.conditions, None, None)
        self.pi = self._gains(controller, self.params)
        """The PI core on this controller's vectors (its integral, gains and limit)."""
        self.pi.prm, self.pi.st = self.params, self.state
        self.params[[kernel.CART1, kernel.WITH_D, kernel.LAW]] = (cart1, with_d,
                                                                  PID_LAW)
        self._n = len(self.fields)
        self._load()

    def _gains(self, c: ControllerSettings, prm: np.ndarray) -> PI:
        """The PI of ``c``'s kp, ki, umax (checked), written into ``prm`` with kd."""
        kp, ki, kd, umax = (getattr(c, k) if k else 0.0 for k in self.keys)
        pi = PI(kp=kp, ki=ki, umax=umax)
        pi.fill(prm)[kernel.KD] = kd
        return pi

    def prepare(self, controller: ControllerSettings,
                x2d: float | None = None) -> Callable[[float], None]:
        gains = np.array(kernel.PID_GAINS)
        prm = self.params.copy()
        self._gains(controller, prm)
        values = prm[gains]  # the integral state stays
        setpoint = self._setpoint(x2d)

        def apply(t: float) -> None:
            setpoint(t)
            self.params[gains] = values

        return apply

    def step(self, t: float, sample: Sample) -> Output:
        """One PI / PD / PID tick."""
        self._follow(t)
        sig = self._sig
        u = kernel.controller_step(self.state, self.params, t, sample.x1, sample.x2, sample.t,
                                   sig)
        v = self.sp.v
        return Output(u, tuple(sig[:self._n].tolist()), sig[SIG_Q2] + v,
                      sig[SIG_Q4] + v)


class StateFeedbackController(ControllerBase):
    """``place`` / ``lqr``: u = −K [ê, z], limited to ``sf_umax`` (with a moving setpoint the
    velocities of ê less the setpoint's); z = ∫ q3 dt on the measured
    q3 (forward Euler over the tick interval, held while the output is saturated in its
    direction). The estimator (control/statefb.py) is corrected with this tick's positions and
    predicted with the force sent, one nominal period ahead. The paper's observer (44) runs
    beside it for the logged q̂ only."""

    fields = STATE_FIELDS

    def __init__(self, name: str, controller: ControllerSettings, model: Mechanics,
                 observer: ObserverSettings, period: float,
                 reference: Reference | None = None) -> None:
        super().__init__(name, controller, model, observer, period, reference)
        c = controller
        self.statefb: StateFeedbackDesign = self._design(c)
        self.K = tuple(float(k) for k in self.statefb.K[0])
        self.estimator = Estimator(self.statefb)
        self.umax = c.sf_umax
        self.z = self.q3_prev = 0.0
        self.winding = False
        self.design = Design(self.observer.conditions, None, None)
        self._load(law=False)

    def _design(self, c: ControllerSettings) -> StateFeedbackDesign:
        return state_feedback_design(
            self.model, self.period, law=self.name, estimator=c.sf_estimator,
            place_poles=np.array(c.place_poles), lqr_q=np.array(c.lqr_q), lqr_r=c.lqr_r,
            observer_poles=np.array(c.observer_poles), kf_force=c.kf_force,
            kf_position=c.kf_position)

    def prepare(self, controller: ControllerSettings,
                x2d: float | None = None) -> Callable[[float], None]:
        """The gain designed again (DesignError when it fails); the estimator, whose settings
        are not live, keeps its gain and state."""
        K = tuple(float(k) for k in self._design(controller).K[0])
        umax = controller.sf_umax
        setpoint = self._setpoint(x2d)

        def apply(t: float) -> None:
            setpoint(t)
            self.K, self.umax = K, umax

        return apply

    def retarget(self, sp: Setpoint) -> None:
        """The estimate ê re-expressed in the new setpoint's coordinates, as the observer."""
        x1d, x2d = self.x1d, self.x2d
        super().retarget(sp)
        self._shift(x1d, x2d)

    def _shift(self, x1d: float, x2d: float) -> None:
        """ê re-expressed from the setpoint ``(x1d, x2d)`` (m) to the current one."""
        e = self.estimator.e
        e[0] += x1d - self.x1d
        e[2] += x2d - self.x2d

    def reset(self, sample: Sample) -> None:
        super().reset(sample)
        self.estimator.reset(sample.x1 - self.x1d, sample.x2 - self.x2d)
        self.z = self.q3_prev = 0.0
        self.winding = False

    def step(self, t: float, sample: Sample) -> Output:
        """One estimator correction, feedback and prediction."""
        self._follow(t)
        x1d = self.x1d
        q1, q3, h = self._observe(t, sample)
        self._shift(x1d, self.x2d)
        ob = self.observer
        est = self.estimator
        e1, e2, e3, e4 = est.correct(q1, q3)
        st = self.state
        active = bool(st[kernel.ACTIVE])
        if active or t >= st[kernel.T_ON]:
            if active and not self.winding:
                self.z += h * self.q3_prev
            st[kernel.ACTIVE] = 1.0
            k = self.K
            u_fb = -(k[0] * e1 + k[1] * (e2 - self.v) + k[2] * e3 + k[3] * (e4 - self.v)
                     + k[4] * self.z)
            umax = self.umax
            u = umax if u_fb > umax else (-umax if u_fb < -umax else u_fb)
            self.winding = u != u_fb and (u_fb > 0.0) == (-k[4] * q3 > 0.0)
            warm = 0.0
        else:
            u = u_fb = 0.0
            warm = 1.0
        est.predict(u)
        st[kernel.U] = u
        self.q3_prev = q3
        return Output(u, (self.x1d, self.x2d, q1, ob.q2, q3, ob.q4, ob.q1, ob.q2, ob.q3, ob.q4,
                          0.0, 0.0, 0.0, e1, e2, e3, e4, self.z, u_fb, warm), e2, e4)


def make_controller(controller: ControllerSettings, model: Mechanics, observer: ObserverSettings,
                    hinf: HinfSettings, period: float,
                    reference: Reference | None = None) -> Controller:
    """The controller of the law ``controller.type`` names (:mod:`ecp210.control.registry`)
    for the model and the control period (s), following ``reference`` (default: the constant
    ``controller.x2d``).

    Raises :class:`~ecp210.errors.DesignError` when a design condition fails (observer (47) with
    configured Ψ, P not positive definite, no solution of (41), poles or weights that admit no
    state-feedback design). A ``python:`` type is built by the session, not here.
    """
    require("period", period, positive(), "make_controller")
    return law_named(controller.type).build(controller, model, observer, hinf, period,
                                            reference)
