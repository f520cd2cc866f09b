"""Physics of the Moreau–Jean plant (1)-(5): linear modes, energy, stiction, equilibria (§2)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecp210.sim.plant import Plant
from ecp210.sim.settings import Perturbation, PlantSettings


def linear_matrix(p: PlantSettings) -> np.ndarray:
    """``ẏ = A y`` for ``y = (x1, v1, x2, v2)`` with Fc = 0 and c = 0 (model (1) made linear)."""
    k, m1, m2 = p.k, p.m1, p.m2
    return np.array([
        [0.0, 1.0, 0.0, 0.0],
        [-k / m1, -p.sigma01 / m1, k / m1, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [k / m2, 0.0, -k / m2, -p.sigma02 / m2],
    ])


def run(plant: Plant, u: float, dt: float, n: int) -> np.ndarray:
    out = np.empty((n + 1, 4))
    s = plant.state
    out[0] = s.x1, s.v1, s.x2, s.v2
    for i in range(n):
        plant.step(u, dt)
        out[i + 1] = s.x1, s.v1, s.x2, s.v2
    return out


LINEAR = PlantSettings(fc1=0.0, fc2=0.0, c=0.0, sigma01=0.8, sigma02=0.3, x1_0=0.01,
                       v2_0=-0.05)


INTEGRATORS = ("substep", "exact")


@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("p", [LINEAR, LINEAR.replace(sigma01=10.0, sigma02=17.0, k=105.0)])
def test_free_oscillation_matches_eigen_solution(p: PlantSettings, integrator: str) -> None:
    """Frequency and decay of the identified one-period map equal those of eig(A) to 1e-4."""
    dt, n = 1e-3, 1500
    y = run(Plant(p.replace(integrator=integrator)), 0.0, dt, n)
    lam, vec = np.linalg.eig(linear_matrix(p))
    t = dt * np.arange(n + 1)
    coef = np.linalg.solve(vec, y[0].astype(complex))
    exact = ((vec * coef) @ np.exp(np.outer(lam, t))).real.T
    amp = np.abs(exact[:, [0, 2]]).max()
    assert np.abs(y[:, [0, 2]] - exact[:, [0, 2]]).max() < 1e-4 * amp
    # identify the period map Φ from the trajectory and compare its modes with eig(A)
    phi = np.linalg.lstsq(y[:-1], y[1:], rcond=None)[0].T
    ident = np.log(np.linalg.eigvals(phi).astype(complex)) / dt
    osc = lam[np.abs(lam.imag) > 0]
    assert osc.size == 2
    for mu in osc:
        got = ident[np.argmin(np.abs(ident - mu))]
        assert abs(got.imag - mu.imag) < 1e-4 * abs(mu.imag)  # frequency
        assert abs(got.real - mu.real) < 1e-4 * abs(mu.real)  # decay


states = st.tuples(*(st.floats(-0.03, 0.03),) * 2, *(st.floats(-0.5, 0.5),) * 2)


@settings(max_examples=60, deadline=None)
@given(y0=states, h=st.sampled_from([1e-6, 1e-5, 1e-4, 1e-3]),
       fc=st.sampled_from([0.0, 0.1, 2.0]), sigma=st.sampled_from([0.0, 10.0]),
       integrator=st.sampled_from(INTEGRATORS))
def test_energy_never_increases_without_input(y0: tuple[float, float, float, float], h: float,
                                               fc: float, sigma: float, integrator: str) -> None:
    x1, x2, v1, v2 = y0
    p = PlantSettings(x1_0=x1, x2_0=x2, v1_0=v1, v2_0=v2, substep=h, fc1=fc, fc2=0.5 * fc,
                      sigma01=sigma, sigma02=0.5 * sigma, integrator=integrator)
    plant = Plant(p)
    e = plant.energy()
    tol = 1e-13 * e + 1e-18  # rounding only
    for _ in range(400):
        plant.step(0.0, h)
        e1 = plant.energy()
        assert e1 <= e + tol
        e = e1


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_force_below_coulomb_level_keeps_cart1_exactly_at_rest(integrator: str) -> None:
    # inside the backlash gap: no spring force
    p = PlantSettings(x1_0=0.001, x2_0=0.0, integrator=integrator)
    plant = Plant(p)
    for u in (0.099, -0.099, 0.1, 0.05):
        for _ in range(200):
            plant.step(u, 1e-3)
            assert plant.state.v1 == 0.0
            assert plant.state.x1 == 0.001
    plant.step(0.12, 1e-3)  # just above Fc1 it slides
    assert plant.state.v1 > 0.0


@settings(max_examples=12, deadline=None)
@given(compression=st.floats(0.006, 0.03), x1=st.floats(-0.02, 0.02),
       fc2=st.sampled_from([0.1, 0.5, 1.5]), k=st.sampled_from([105.0, 375.0]),
       integrator=st.sampled_from(INTEGRATORS))
def test_released_from_rest_settles_in_the_equilibrium_set(compression: float, x1: float,
                                                           fc2: float, k: float,
                                                           integrator: str) -> None:
    """§2: at rest, x2 ∈ [ζ − c/2 − Fc2/k, ζ + c/2 + Fc2/k] with ζ the final x1."""
    p = PlantSettings(x1_0=x1, x2_0=x1 - compression, fc2=fc2, k=k, substep=2e-5,
                      integrator=integrator)
    plant = Plant(p)
    for _ in range(4000):
        plant.step(0.0, 1e-3)
        if plant.state.v1 == 0.0 and plant.state.v2 == 0.0:
            break
    s = plant.state
    assert s.v1 == 0.0 and s.v2 == 0.0
    zeta = s.x1
    slack = p.c / 2 + p.fc2 / p.k
    assert zeta - slack <= s.x2 <= zeta + slack
    plant.step(0.0, 0.1)
    assert (plant.state.x1, plant.state.x2) == (s.x1, s.x2)  # an equilibrium: it stays


def stick_slip_inputs(n: int) -> list[float]:
    """A piecewise constant force that makes both carts stick, slip and hit the spring."""
    levels = [0.0, 0.6, 0.08, -0.9, 0.0, 1.5, -0.05, 0.3, -1.2, 0.09]
    return [levels[(i // 200) % len(levels)] for i in range(n)]


def test_halving_the_substep_changes_a_2s_trajectory_by_less_than_1e_5_m() -> None:
    us = stick_slip_inputs(2000)
    base = PlantSettings(w2=Perturbation(kind="sine", amplitude=0.2, omega=7.0),
                         integrator="substep")
    ys = []
    for h in (1e-5, 5e-6):
        plant = Plant(base.replace(substep=h))
        y = np.empty((len(us), 2))
        for i, u in enumerate(us):
            plant.step(u, 1e-3)
            y[i] = plant.state.x1, plant.state.x2
        ys.append(y)
    assert np.abs(ys[0]).max() > 0.01  # it did move (through the gap, into the spring)
    assert np.abs(ys[0] - ys[1]).max() < 1e-5


def test_perturbations_act_on_their_carts() -> None:
    """A constant w2 above Fc2 moves cart 2 only; a step w1 switches on at t0."""
    plant = Plant(PlantSettings(w2=Perturbation(kind="constant", amplitude=0.5)))
    plant.step(0.0, 0.01)
    assert plant.state.v2 > 0.0 and plant.state.v1 == 0.0
    plant = Plant(PlantSettings(w1=Perturbation(kind="step", amplitude=-0.5, t0=0.0505)))
    for _ in range(50):
        plant.step(0.0, 1e-3)
    assert plant.state.x1 == 0.0
    plant.step(0.0, 1e-3)
    assert plant.state.v1 < 0.0


def test_bad_step_arguments_are_rejected() -> None:
    plant = Plant(PlantSettings())
    with pytest.raises(ValueError, match="force u"):
        plant.step(math.nan, 1e-3)
    with pytest.raises(ValueError, match="dt"):
        plant.step(0.0, 0.0)


def trajectory(p: PlantSettings, us: list[float]) -> np.ndarray:
    plant = Plant(p)
    y = np.empty((len(us), 4))
    for i, u in enumerate(us):
        plant.step(u, 1e-3)
        s = plant.state
        y[i] = s.x1, s.v1, s.x2, s.v2
    return y


@pytest.mark.parametrize("p", [
    PlantSettings(),
    PlantSettings(k=105.0, fc2=0.5, c=0.004),
    PlantSettings(w1=Perturbation(kind="sine", amplitude=0.03, omega=1.0),
                  w2=Perturbation(kind="step", amplitude=0.15, t0=0.7777)),
])
def test_exact_path_matches_the_10us_reference(p: PlantSettings) -> None:
    """Event-driven exact propagation == the Moreau–Jean reference within 1e-6 m (2 s of
    stick-slip and spring contact), with the same stick/slip pattern."""
    us = stick_slip_inputs(2000)
    ex = trajectory(p.replace(integrator="exact"), us)
    ref = trajectory(p.replace(integrator="substep", substep=1e-5), us)
    assert np.abs(ex[:, [0, 2]] - ref[:, [0, 2]]).max() < 1e-6
    stuck_ex, stuck_ref = ex[:, [1, 3]] == 0.0, ref[:, [1, 3]] == 0.0
    assert stuck_ref.any() and (~stuck_ref).any()
    assert (stuck_ex != stuck_ref).mean() < 0.01  # stick phases agree (up to event timing)


def test_exact_path_splits_long_periods() -> None:
    """A 20 ms period (beyond one exponential chunk) agrees with twenty 1 ms periods."""
    p = PlantSettings(x1_0=0.02, v2_0=0.1)
    a, b = Plant(p), Plant(p)
    for _ in range(50):
        a.step(0.3, 0.02)
        for _ in range(20):
            b.step(0.3, 1e-3)
    assert abs(a.state.x1 - b.state.x1) < 1e-12 and abs(a.state.x2 - b.state.x2) < 1e-12


def pulse_displacement(F: float, tau: float, m: float, sigma: float, fc: float) -> float:
    """Where a free cart at rest ends after a force ``F`` (> fc) held for ``tau``: by hand,
    m v' = F − fc − σ v while pushed, m v' = −fc − σ v after, until v = 0 (then it sticks)."""
    lam = sigma / m
    vi = (F - fc) / sigma                 # the velocity the push tends to
    v1 = vi * (1.0 - math.exp(-lam * tau))
    x1 = vi * (tau - (1.0 - math.exp(-lam * tau)) / lam)
    vs = -fc / sigma                      # the velocity friction alone tends to
    ts = math.log((v1 - vs) / -vs) / lam  # v(ts) = 0
    return x1 + vs * ts + (v1 - vs) * (1.0 - math.exp(-lam * ts)) / lam


@pytest.mark.parametrize(("integrator", "tol"), [("exact", 1e-9), ("substep", 2e-6)])
def test_a_w2_pulse_gives_cart_2_its_hand_computed_push(integrator: str, tol: float) -> None:
    """A 1.5 N, 50.3 ms [plant.w2] pulse from t = 0.1004 s (switching inside periods) on the
    Table 1 plant at rest, no control: cart 2 alone moves (the push stays inside the backlash
    gap, the spring slack), from t0 on, and stops where the impulse response says."""
    p = PlantSettings(integrator=integrator,
                      w2=Perturbation(kind="pulse", amplitude=1.5, t0=0.1004, duration=0.0503))
    want = pulse_displacement(1.5, 0.0503, p.m2, p.sigma02, p.fc2)
    assert 2e-3 < want < p.c / 2  # it moves, but not across the gap
    y = trajectory(p, [0.0] * 400)
    assert np.all(y[:100, 2] == 0.0) and y[100, 2] > 0.0  # nothing before t0
    assert np.all(y[:, 0] == 0.0) and np.all(y[:, 1] == 0.0)  # cart 1 never moves
    assert abs(y[-1, 2] - want) < tol and y[-1, 3] == 0.0  # stopped where it must
    assert p.w2(0.1004) == 1.5 and p.w2(0.1003) == 0.0 and p.w2(0.1508) == 0.0
