"""Closed loop in lockstep: simulated plant + encoders + amplifier and the controller, 1 ms
zero-order hold, in a plain fixed-step loop (no rig executive: control and sim only).

Settling is measured from the activation of the controller (the end of ``controller.warmup``,
§5: the controller starts after the observer's settling time); the time from t = 0 is that plus
the warm-up (0.3 s by default). ``python tests/test_closed_loop.py`` prints the table of the
measured figures quoted in the docstrings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from ecp210.rig.config import Config, load_config
from ecp210.rig.session import controller_for
from ecp210.sample import Sample
from ecp210.sim.plant import Plant
from ecp210.sim.sensors import Actuator, Encoder

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
BAND = 5e-4
"""±0.5 mm around x2d."""


@dataclass
class Run:
    """Arrays of one closed-loop run from the activation tick on, plus the trip time."""

    t: np.ndarray
    x1: np.ndarray
    x2: np.ndarray
    u: np.ndarray
    s: np.ndarray
    x2d: float
    tripped: float
    """Time after activation at which a travel limit of [safety] was crossed (nan: never)."""

    @property
    def settle(self) -> float:
        """Time after activation from which |x2 − x2d| <= 0.5 mm for good (inf: never)."""
        out = np.flatnonzero(np.abs(self.x2 - self.x2d) > BAND)
        if len(out) == 0:
            return 0.0
        return math.inf if out[-1] + 1 >= len(self.t) else float(self.t[out[-1] + 1])

    @property
    def steady(self) -> float:
        """max |x2 − x2d| over the last second (m)."""
        last = self.t >= self.t[-1] - 1.0
        return float(np.max(np.abs(self.x2[last] - self.x2d)))

    def s_max_after(self, t0: float) -> float:
        """max |s| from ``t0`` (s after activation) on."""
        return float(np.max(np.abs(self.s[self.t >= t0])))


def simulate(cfg: Config, duration: float = 6.0) -> Run:
    """Run ``duration`` seconds (from t = 0); stop early when a travel limit is crossed."""
    dt = cfg.loop.period
    plant, enc, act = Plant(cfg.plant), Encoder(cfg.plant.encoder), Actuator(cfg.plant.actuator)
    ctl = controller_for(cfg)
    i_s = ctl.fields.index("s")
    c1, c2 = enc.counts_per_m1, enc.counts_per_m2
    sf = cfg.safety
    n = round(duration / dt)
    rows = np.zeros((n, 5))
    tripped = math.nan
    for i in range(n):
        st = plant.state
        n1, n2 = enc.counts(st.x1, st.x2)
        sample = Sample(i, i * dt, n1 / c1, n2 / c2)
        if i == 0:
            ctl.reset(sample)
        out = ctl.step(i * dt, sample)
        rows[i] = (i * dt, st.x1, st.x2, out.u, out.signals[i_s])
        if not (sf.x1_min <= st.x1 <= sf.x1_max and sf.x2_min <= st.x2 <= sf.x2_max):
            tripped = i * dt
            rows = rows[:i + 1]
            break
        plant.step(act.force(out.u), dt)
    t_on = round(cfg.controller.warmup / dt) * dt
    rows = rows[rows[:, 0] >= t_on - 0.5 * dt]
    return Run(rows[:, 0] - t_on, rows[:, 1], rows[:, 2], rows[:, 3], rows[:, 4],
               cfg.controller.x2d, tripped - t_on)


PAPER_GEOMETRY = {"geometry": "plan"}
"""The paper's law exactly: cart 1 rests where (9)/(10) puts it (the findings below are
about that law; ``[controller] geometry``)."""


def config(name: str, **sections: dict) -> Config:
    return load_config(CONFIGS / f"{name}.toml").with_overrides(**sections)


def quasi_sliding_band(cfg: Config) -> float:
    """|s| a 1 kHz loop can hold: q̂2 chatters at ~2 k3 T (observer (44), explicit Euler) and s
    moves by ~β T per tick; allow 4 (k3 + β) T (5.4e-3 for the paper's gains, against the
    |s(0)| = 0.025 of a start with s0 = "zero")."""
    return 4.0 * (cfg.observer.k3 + cfg.controller.beta) * cfg.loop.period


@pytest.mark.parametrize("name", ["paper", "w1"])
def test_paper_gains_and_printed_P_settle_within_1_5_s_to_half_a_millimetre(name: str) -> None:
    """The paper's claim (Figs. 5, 6) holds with the printed P_ε, s0 = "paper-literal",
    q̂(0) = 0 and the 0.3 s warm-up: measured settle 1.28 s after activation (1.58 s from
    t = 0), steady error 0.29 mm (paper) / 0.28 mm (w1, (48)): the stiction band Fc2/k =
    0.27 mm of cart 2 against the spring, plus an encoder count. |s| stays within 3.3e-3,
    inside the quasi-sliding band."""
    cfg = config(name)
    run = simulate(cfg)
    assert math.isnan(run.tripped)
    assert run.settle <= 1.5, f"{name}: settle {run.settle:.3f} s after activation"
    assert run.steady <= BAND, f"{name}: steady error {run.steady * 1e3:.3f} mm"
    assert run.s_max_after(0.0) < quasi_sliding_band(cfg), run.s_max_after(0.0)


def test_measured_observer_start_needs_no_warmup() -> None:
    """With start = "measured" (q̂1, q̂3 = measured) and no warm-up, the same bounds hold from
    t = 0 (measured 1.29 s, 0.27 mm)."""
    run = simulate(config("paper", observer={"start": "measured"}, controller={"warmup": 0.0}))
    assert run.settle <= 1.5 and run.steady <= BAND, (run.settle, run.steady)


@pytest.mark.parametrize(("sections", "why"), [
    ({"controller": {"warmup": 0.0}}, "q̂(0) = 0 and no warm-up: the law acts on q̂2 ≈ −0.07 "
                                      "m/s during the observer transient (measured 0.99 mm)"),
    ({"controller": {"s0": "zero"}}, "s0 = 'zero': a reaching phase from s = −0.025 (measured "
                                     "0.90 mm)"),
])
def test_other_readings_of_section_6_stop_about_a_millimetre_off(sections: dict, why: str) -> None:
    """FINDING (design.md #6/#7): the steady error depends on the transient, because cart 2
    sticks wherever the last push leaves it and the H∞ stage holds cart 1 inside the gap."""
    controller = {**sections.get("controller", {}), **PAPER_GEOMETRY}
    run = simulate(config("paper", **{**sections, "controller": controller}))
    assert BAND < run.steady < 3 * BAND, f"{why}; got {run.steady * 1e3:.3f} mm"
    assert run.settle == math.inf


@pytest.mark.parametrize("name", ["paper", "w1"])
def test_synthesized_P_pushes_cart_2_about_4_mm_past_and_leaves_it_there(name: str) -> None:
    """FINDING (design.md #3): the stabilising solution of (41) has K3 = 5e-3 (vs 18.8
    printed), so u∞ barely reacts to q3 and the sliding dynamics (23) are close to
    q̈1 + q̇1 + q1 = 0 (ζ = 0.5): cart 1 overshoots x1d by e^(−π/√3) ≈ 16 % of the 25 mm
    step, pushes cart 2 4.0 mm past x2d (w1: 4.0 mm), returns to x1d inside the gap and cannot
    pull it back (backlash) where (9)/(10) rests it. x2 never enters ±0.5 mm; the sliding
    mode itself works. (With ``geometry = "state"`` cart 1 goes round and pulls it back:
    tests/test_regulate.py.)"""
    cfg = config(name, hinf={"P": "synthesized"}, controller=PAPER_GEOMETRY)
    run = simulate(cfg, 10.0)
    x1d = run.x2d + cfg.model.c / 2
    assert run.settle == math.inf
    assert 3e-3 < run.x2[-1] - run.x2d < 5e-3, f"{name}: {run.steady * 1e3:.3f} mm"
    overshoot = (np.max(run.x1) - x1d) / x1d
    assert overshoot == pytest.approx(math.exp(-math.pi / math.sqrt(3.0)), rel=0.25)
    assert abs(run.x1[-1] - run.x2[-1]) < cfg.model.c / 2          # spring slack, in the gap
    assert run.s_max_after(0.0) < quasi_sliding_band(cfg)


@pytest.mark.parametrize("P", ["paper", "synthesized"])
def test_k105_plant_with_the_375_model_runs_away(P: str) -> None:
    """FINDING (design.md #5/#7, against §6.2's 'acceptable performance'): with the 105 N/m
    spring and the 375 N/m model, (15) over-compensates the contact force by 270 N/m · (δx −
    c/2): positive feedback that β/N(s) ≤ 3.5 cannot dominate. Cart 1 leaves the travel limit
    0.58 s (printed P) / 0.97 s (synthesized) after activation; the rig's supervisor would
    trip to 0 N there."""
    run = simulate(config("k105", hinf={"P": P}), duration=3.0)
    assert run.tripped < 1.5, run.tripped
    assert np.max(np.abs(run.u)) > 10.0
    assert abs(run.s[-1]) > 10 * quasi_sliding_band(load_config())


def test_hinf_stand_in_stalls_on_cart_1_coulomb_friction() -> None:
    """The `hinf` baseline ((15) without λ and the discontinuous term) leaves Fc1 sign(q2)
    uncompensated: cart 1 sticks once −q1 − q2 + u∞ < Fc1/m1 and cart 2 stops 16 mm short."""
    run = simulate(config("paper", controller={"type": "hinf"}))
    assert run.steady > 0.01, run.steady


def test_pi_baseline_reaches_the_setpoint_slowly_with_overshoot() -> None:
    """Default PI (kp 150 N/m, ki 120 N/(m s), 5 N): measured settle 3.5 s, overshoot 2 mm,
    steady error < 0.01 mm: slower than the paper's law, but its integral breaks stiction."""
    run = simulate(config("paper", controller={"type": "pi"}), duration=8.0)
    assert 2.0 < run.settle < 5.0, run.settle
    assert run.steady < 1e-4, run.steady
    assert np.max(run.x2 - run.x2d) > 1e-3


def table() -> None:
    """Print the measured figures (settle after activation, steady error, |s| after)."""
    for name in ("paper", "w1", "k105"):
        for P in ("paper", "synthesized"):
            cfg = config(name, hinf={"P": P})
            run = simulate(cfg, 10.0)
            if math.isnan(run.tripped):
                print(f"{name:6s} P={P:12s} settle {run.settle:6.3f} s after activation, "
                      f"steady {run.steady * 1e3:6.3f} mm, max|s| {run.s_max_after(0.0):.3g}")
            else:
                print(f"{name:6s} P={P:12s} travel limit crossed {run.tripped:.3f} s after "
                      f"activation (|u| up to {np.max(np.abs(run.u)):.3g} N)")


if __name__ == "__main__":
    table()
