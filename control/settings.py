"""Controller settings: sections ``[controller]``, ``[reference]``, ``[observer]`` and ``[hinf]``
of the config.

Defaults are the gains of §6 of the paper. Each setting that resolves an inconsistency of the
paper (docs/design.md, "The paper, exactly") says so in its description.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NoReturn

from ecp210.control.registry import registered
from ecp210.errors import ConfigError
from ecp210.settings import (
    Check,
    Settings,
    boolean,
    choice,
    either,
    integer,
    matrix,
    nonneg,
    param,
    positive,
    real,
    rule,
    vector,
)

PYTHON_PREFIX = "python:"

# Upper bounds of the gains (docs/live.md, "Bounds"): past them a law only saturates the force
# or asks for more than a 1 kHz loop resolves; the same in a file and in a live change.
FORCE_MAX = 100.0
"""N: an output limit (10x the rig's 10 N; [safety] force_limit clamps below it anyway)."""
BETA_MAX = 100.0
"""m/s²: m1 β of (15) is 100 N at m1 = 1 kg, 10x the force limit: more only saturates."""
RATE_MAX = 1000.0
"""1/s: a surface gain λ of (14)/(15) past the loop rate is not resolved at 1 kHz."""
KI3_MAX = 1e4
"""1/s³: the q3 integral then grows at most 0.03 m/s² a tick at |q3| = i3_zone = 3 mm."""
TRAVEL = 0.1
"""m: the travel window of the setpoint ([-0.05, 0.05])."""
KP_MAX = 1e6
"""N/m: 10 N at 10 µm (about two encoder counts): past it one count of error saturates."""
KI_MAX = 1e7
"""N/(m s): one count of error (4.4 µm) then integrates 0.044 N a tick."""
KD_MAX = 1e4
"""N s/m: 10 N at 1 mm/s of observed velocity."""
POLE_MAX = 1e4
"""rad/s: a pole 10x the loop rate (exp(p T) < 5e-5: already a deadbeat pole)."""
WEIGHT_MAX = 1e12
"""LQR weights: 1e12 spans every useful Q/R ratio; past it the Riccati solution loses precision."""


def python_class() -> Check:
    """``python:package.module:Class`` (a user controller class, imported by the session)."""
    allowed = "'python:package.module:Class'"

    def check(v: Any) -> str | None:
        if not isinstance(v, str) or not v.startswith(PYTHON_PREFIX):
            return allowed
        module, sep, name = v[len(PYTHON_PREFIX):].partition(":")
        parts = module.split(".")
        if not sep or not name.isidentifier() or not all(p.isidentifier() for p in parts):
            return allowed
        return None

    ident = r"[A-Za-z_][A-Za-z0-9_]*"
    return rule(check, allowed, {"type": "string",
                                 "pattern": f"^python:{ident}(\\.{ident})*:{ident}$"})


class Table(dict[str, Any]):
    """An immutable, hashable TOML table (a frozen settings object may hold it)."""

    def _frozen(self, *args: Any, **kwargs: Any) -> NoReturn:
        raise TypeError("a settings table is immutable; use with_overrides")

    __setitem__ = __delitem__ = clear = pop = popitem = setdefault = update = _frozen

    def __hash__(self) -> int:  # type: ignore[override]
        return hash(tuple(sorted((k, repr(v)) for k, v in self.items())))

    def __reduce__(self) -> tuple[Any, ...]:
        return (Table, (dict(self),))


def table() -> Check:
    """A TOML table of scalar values or lists (a registered law's own settings, checked by
    its ``Law.options``)."""

    def check(v: Any) -> str | None:
        ok = isinstance(v, Mapping) and all(
            isinstance(k, str) and isinstance(x, int | float | str | bool | list | tuple)
            for k, x in v.items())
        return None if ok else "a table of numbers, strings, booleans or lists"

    return check


@dataclass(frozen=True)
class ControllerSettings(Settings):
    """Section ``[controller]``: which law, its gains (§6) and the setpoint."""

    type: str = param(
        "smc-hinf", either(registered(), python_class()),
        "control law, a registered one (ecp210.control.registry): the paper's 'smc-hinf', "
        "'hinf', 'smc'; the classical 'pi' (PI on x2), "
        "'pd1' / 'pid1' (collocated PD / PID on cart 1, to x1d), 'pd2' (non-collocated PD on "
        "cart 2), 'place' / 'lqr' (full-state feedback on the engaged-spring linearisation, "
        "with the estimator of sf_estimator), a lab's own law registered in the entry-point "
        "group 'ecp210.controller'; or 'python:package.module:Class', a user "
        "controller class (the interface of ecp210.run(controller=...)), built with no "
        "arguments or with config=<the Config> when its constructor takes it")
    x2d: float = param(0.02, real(-0.05, 0.05), "cart-2 setpoint (paper: 2.0 cm)", "m")
    beta: float = param(0.35, positive(BETA_MAX),
                        "discontinuous gain β of (15); multiplied by m1 in (15), so an "
                        "acceleration (§6 prints 'N', the same number for m1 = 1 kg)", "m/s²")
    lam: float = param(0.05, nonneg(RATE_MAX), "surface gain λ of (15)", "1/s")
    delta0: float = param(0.1, real(0.0, 1.0, lo_open=True), "reaching law δ0 of (16), in (0, 1]")
    alpha: float = param(10.0, positive(1e12), "reaching law α of (16)")
    p: float = param(10.0, positive(100.0), "reaching law exponent p of (16)")
    s0: str = param("paper-literal", choice("paper-literal", "zero"),
                    "surface integrator start at activation: 'paper-literal' sets the ∫q1 "
                    "state so that s(0) = 0 as §6 states; 'zero' starts both integrals of (14) "
                    "at 0 (a reaching phase first; measured: x2 then stops ~0.9 mm off, "
                    "design.md #6)")
    w1_bound: float = param(0.0, nonneg(), "M of (7) used to report the sliding condition", "N")
    sliding_check: str = param(
        "refuse", choice("refuse", "warn"),
        "beta violating the sliding condition (18) for the model (smc-hinf, smc): 'refuse' the "
        "configuration (exit 2), or 'warn' in the start line and the log and run it on purpose")
    ki3: float = param(
        0.0, nonneg(KI3_MAX),
        "integral action on q3, beyond the paper (configs/robust.toml): u∞ of (42) gets "
        "−ki3 ∫ q3 dt, the integral running only while |q3| < i3_zone and |q̂4| < i3_vmax; it "
        "removes the stall "
        "of cart 2 in the backlash/stiction equilibrium set (design.md #7). 0 = the paper",
        "1/s³")
    i3_zone: float = param(0.003, positive(TRAVEL), "|q3| below which the ki3 integral runs", "m")
    i3_vmax: float = param(1.0, positive(10.0),
                           "the ki3 integral runs only while |q̂4| < i3_vmax (cart 2 at rest: "
                           "it then pushes only against stiction, no wind-up while cart 2 "
                           "moves); 1 m/s = no condition", "m/s")
    geometry: str = param(
        "state", choice("state", "plan"),
        "where cart 1 rests against cart 2 at a setpoint at rest (x1d = x2d ± c/2): 'state' = "
        "on the side that moves cart 2 towards its target, from where cart 2 is at every "
        "setpoint change and whenever it stops more than side_band on the wrong side "
        "(docs/design.md, Setpoints); 'plan' = the side the profile last pushed from, fixed at "
        "configuration time (the paper's (9)/(10) for its step from rest at 0)")
    side_band: float = param(
        0.0005, positive(),
        "with geometry 'state': how far cart 2 may stand on the wrong side of its target "
        "before cart 1 goes round the backlash gap (the hysteresis of the side)", "m")
    side_vmax: float = param(
        0.005, positive(),
        "with geometry 'state': cart 2 counts as stopped on the wrong side below this "
        "observed speed |q̂4| (a setpoint change decides at once, whatever the speed)", "m/s")
    side_rate: float = param(
        0.03, nonneg(),
        "with geometry 'state': the speed of x1d round the backlash gap when cart 1 changes "
        "side with no setpoint change (a ramp of c at this speed; 0 = a step of c, with which "
        "the paper's gains push cart 2 ~4 mm past again: a limit cycle, docs/report.md)", "m/s")
    timebase: str = param(
        "tick", choice("tick", "rig"),
        "interval the observer (44), the surface (14) and the PI integrate over: 'tick' = "
        "t − t_prev of the scheduled tick times (the nominal period, more after a skipped "
        "tick; a fixed-step Simulink model); 'rig' = the measured sampling period, the "
        "difference of the samples' own time stamps (the rig's clock; sim:// plant time)")
    warmup: float = param(
        0.3, nonneg(),
        "hold 0 N this long while the observer converges, then start the surface integrals (§5: "
        "'the controller will be activated after the settling-time of the observer'). 0.3 s = "
        "the measured settling time of (44) from q̂(0) = 0 (0.21 s) plus margin; with 0 and "
        "q̂(0) = 0 the law acts on a wrong q̂2 and x2 stops ~1 mm off (tests/test_closed_loop.py)",
        "s")
    pi_kp: float = param(150.0, nonneg(KP_MAX),
                         "PI baseline proportional gain on the x2 error; with the carts engaged "
                         "(1.6 kg, 27 kg/s) 150 N/m gives ζ ≈ 0.87, ωn ≈ 9.7 rad/s", "N/m")
    pi_ki: float = param(120.0, nonneg(KI_MAX),
                         "PI baseline integral gain; tuned on configs/paper.toml (grid kp 30-800, "
                         "ki 20-400): settles in 3.5 s, 2 mm overshoot, steady error < 0.01 mm "
                         "(the integral breaks the stiction the paper's law leaves)", "N/(m s)")
    pi_umax: float = param(5.0, positive(FORCE_MAX), "PI baseline output limit (anti-windup: no "
                           "integration while saturated in the error's direction)", "N")
    pd1_kp: float = param(400.0, nonneg(KP_MAX),
                          "pd1 / pid1: proportional gain on the cart-1 error x1d − x1 "
                          "(collocated; x1d = x2d + c/2 by (9)/(10))", "N/m")
    pd1_kd: float = param(20.0, nonneg(KD_MAX),
                          "pd1 / pid1: derivative gain on the observed cart-1 velocity q̂2 "
                          "of (44)", "N s/m")
    pid1_ki: float = param(400.0, nonneg(KI_MAX),
                           "pid1: integral gain on the cart-1 error (anti-windup as pi_umax)",
                           "N/(m s)")
    pd2_kp: float = param(150.0, nonneg(KP_MAX),
                          "pd2: proportional gain on the cart-2 error x2d − x2 (non-collocated)",
                          "N/m")
    pd2_kd: float = param(5.0, nonneg(KD_MAX),
                          "pd2: derivative gain on the observed cart-2 velocity q̂4 of (44)",
                          "N s/m")
    pd_umax: float = param(5.0, positive(FORCE_MAX), "pd1 / pid1 / pd2 output limit", "N")
    place_poles: tuple[float, ...] = param(
        (-8.0, -10.0, -12.0, -20.0, -25.0), vector(5, lo=-POLE_MAX, hi=0.0, hi_open=True),
        "place: continuous closed-loop poles of the engaged-spring linearisation augmented "
        "with ∫(x2 − x2d) dt (five reals < 0; mapped to exp(p T))", "rad/s")
    lqr_q: tuple[float, ...] = param(
        (0.0, 0.0, 1e5, 0.0, 1e6), vector(5, lo=0.0, hi=WEIGHT_MAX),
        "lqr: diagonal state weights on (x1 − x1d, ẋ1, x2 − x2d, ẋ2, ∫(x2 − x2d) dt); the "
        "last must be > 0. Picked on configs/paper.toml from three candidates "
        "(docs/report.md, 'Classical controllers')", "1/m², s²/m², 1/(m s)²")
    lqr_r: float = param(1.0, real(1.0 / WEIGHT_MAX, WEIGHT_MAX), "lqr: weight on u²", "1/N²")
    sf_estimator: str = param(
        "kalman", choice("observer", "kalman"),
        "place / lqr state estimate from the two encoders: 'observer' = Luenberger with "
        "observer_poles, 'kalman' = steady-state Kalman filter (kf_force, kf_position)")
    observer_poles: tuple[float, ...] = param(
        (-40.0, -45.0, -50.0, -55.0), vector(4, hi=0.0, hi_open=True),
        "sf_estimator = 'observer': continuous estimator poles (real, < 0)", "rad/s")
    kf_force: float = param(0.1, positive(),
                            "sf_estimator = 'kalman': variance of the unmodelled force on cart "
                            "1 (Coulomb friction, backlash)", "N²")
    kf_position: float = param(1e-10, positive(),
                               "sf_estimator = 'kalman': variance of each encoder reading "
                               "(one count of 226 000 /m: 1.6e-12 m² of quantisation)", "m²")
    sf_umax: float = param(5.0, positive(FORCE_MAX), "place / lqr output limit", "N")
    options: Mapping[str, Any] = param(
        Table(), table(),
        "[controller.options]: the settings of a registered law of its own (a lab's law: "
        "its Law.options declares the keys, their checks and units); empty for the built-in "
        "laws")

    def validate(self) -> None:
        from ecp210.control.reaching import reaching_refusal

        if not isinstance(self.options, Table):
            object.__setattr__(self, "options", Table(self.options))
        if why := reaching_refusal(self.alpha, self.p):
            raise ConfigError(f"p = {self.p!r}: {why}")


@dataclass(frozen=True)
class ObserverSettings(Settings):
    """Section ``[observer]``: gains k1..k8 of (44) (paper §6) and the initial state."""

    k1: float = param(1.0, positive(), "observer gain k1 of (44)")
    k2: float = param(7.0, nonneg(), "observer gain k2 of (44)")
    k3: float = param(1.0, positive(), "observer gain k3 of (44)")
    k4: float = param(10.0, nonneg(), "observer gain k4 of (44)")
    k5: float = param(1.0, positive(), "observer gain k5 of (44)")
    k6: float = param(7.0, nonneg(), "observer gain k6 of (44)")
    k7: float = param(1.0, positive(), "observer gain k7 of (44)")
    k8: float = param(10.0, nonneg(), "observer gain k8 of (44)")
    start: str = param("zero", choice("zero", "measured"),
                       "q̂(0): 'zero' as §6 states (q̂(0) = 0; needs controller.warmup), or "
                       "the measured positions (q̂2 = q̂4 = 0)")
    discretisation: str = param(
        "explicit", choice("explicit", "implicit"),
        "'explicit' = forward Euler at the period, as the paper's 1 kHz Simulink model (chatters "
        "at ~2 k3 T in q̂2); 'implicit' = backward Euler of the injection terms (ours, no "
        "numerical chattering)")
    psi1: float = param(0.0, nonneg(), "bound Ψ1 of (46) checked against (47); 0 skips", "m/s²")
    psi2: float = param(0.0, nonneg(), "bound Ψ2 of (46) checked against (47); 0 skips", "m/s²")


@dataclass(frozen=True)
class HinfSettings(Settings):
    """Section ``[hinf]``: the H∞ stage (41)/(42)."""

    gamma: float = param(1.0, positive(), "attenuation level γ of (41)")
    rho: float = param(1.0, positive(), "output weight ρ of (30)")
    eps: float = param(0.0, nonneg(), "perturbation ε of (41) (paper: 0)")
    P: str | tuple[tuple[float, ...], ...] = param(
        "paper", either(choice("paper", "synthesized"), matrix(4, 4)),
        "P of (42): 'paper' = the printed P_ε (does NOT solve (41): residual ‖·‖_F = 898 "
        "for g2 = e1, 3.7 for e2, design.md #1; x2 settles 1.28 s after activation to 0.28 mm), "
        "'synthesized' = the stabilising solution of (41) (residual ~1e-11; its q3 gain is "
        "5e-3; measured: cart 1 overshoots and leaves x2 ~4 mm PAST x2d, where design.md #3 "
        "expected short), or an explicit symmetric 4x4 matrix (docs/report.md)")
    g2: str = param("e1", choice("e1", "e2"),
                    "input direction of u∞: 'e1' = g2 = [1 0 0 0]ᵀ as printed in (37) "
                    "(u∞ uses row 1 of P), 'e2' = [0 1 0 0]ᵀ as (15) injects it (design.md #2; "
                    "with the printed P: settles in ~3.4 s to ~0.03 mm, docs/report.md)")
    enabled: bool = param(True, boolean(), "false forces u∞ ≡ 0")

    def validate(self) -> None:
        if isinstance(self.P, tuple):
            for i in range(4):
                for j in range(i):
                    if abs(self.P[i][j] - self.P[j][i]) > 1e-9 * (1 + abs(self.P[i][j])):
                        raise ConfigError(f"P = {self.P!r}: must be symmetric (P[{i}][{j}] "
                                          f"!= P[{j}][{i}])")


def profile_text() -> Check:
    """A reference profile, ``KIND:ARGS@SECONDS, ...`` (control/profile.py); "" = none."""

    def check(v: Any) -> str | None:
        from ecp210.control.profile import parse_profile

        if not isinstance(v, str):
            return "a string"
        try:
            parse_profile(v)
        except ConfigError as exc:
            return f"a profile 'KIND:ARGS@SECONDS, ...' ({exc})"
        return None

    return rule(check, "a profile 'KIND:ARGS@SECONDS, ...' or '' (none)", {"type": "string"})


@dataclass(frozen=True)
class ReferenceSettings(Settings):
    """Section ``[reference]``: the cart-2 setpoint as a function of time (control/profile.py).

    Without a profile the setpoint is ``[controller] x2d`` from t = 0 on, the paper's step."""

    profile: str = param(
        "", profile_text(),
        "segments 'KIND:ARGS@SECONDS' separated by commas: 'X@T' or 'step:X@T' (jump to X m, "
        "dwell T s), 'hold@T', 'ramp:X@T', 'cubic:X@T', 'minjerk:X@T' (moves to X in T), "
        "'sine:A/F@T', 'chirp:A/F0/F1@T' (around the current value), 'csv:PATH' (time, x2d "
        "waypoints joined by PCHIP); '' = the constant [controller] x2d (which a profile "
        "replaces)")
    start: float = param(0.0, real(-0.05, 0.05),
                         "value the first segment starts from (the carts' rest position)", "m")
    repeat: int = param(1, integer(1, 10_000), "times the profile runs, then its last value "
                        "is held")
    v_max: float = param(0.1, positive(),
                         "largest setpoint speed a segment may ask for (a step's jump is not "
                         "a speed: it is the controller's transient)", "m/s")
    a_max: float = param(2.0, positive(),
                         "largest setpoint acceleration a segment may ask for (a ramp's "
                         "corners are not counted: use cubic or minjerk for bounded "
                         "acceleration)", "m/s²")
