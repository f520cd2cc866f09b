"""Exact path: one-time work up front, own matrix exponential, closed forms in the gap."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

import ecp210.sim.expm
from ecp210.sim.expm import expm
from ecp210.sim.params import DECOUPLES, MODES, flows, mode_matrix, pack
from ecp210.sim.plant import Plant
from ecp210.sim.settings import Perturbation, PlantSettings

DT = 1e-3
MOVES = [0.0] * 5 + [0.5] * 30 + [-0.6] * 40 + [3.0] * 80 + [-3.0] * 120 + [0.05] * 30
"""From rest: slip both ways, stop, stick, spring contact on both sides."""


def count_expm(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls = [0]

    def counted(a: np.ndarray) -> np.ndarray:
        calls[0] += 1
        return expm(a)

    monkeypatch.setattr(ecp210.sim.expm, "expm", counted)
    return calls


@pytest.mark.parametrize("w1", [Perturbation(), Perturbation(kind="sine", amplitude=0.03)])
def test_no_exponential_is_computed_once_the_carts_move(monkeypatch: pytest.MonkeyPatch,
                                                        w1: Perturbation) -> None:
    calls = count_expm(monkeypatch)
    plant = Plant(PlantSettings(w1=w1))
    plant.step(0.0, DT)  # the driver's first step, at open, at rest: the one-time work
    assert calls[0] >= 1
    before = calls[0]
    x1 = set()
    for u in MOVES:
        plant.step(u, DT)
        x1.add(plant.state.x1)
    assert len(x1) > 100  # it did move
    assert calls[0] == before


def test_prepare_covers_another_period(monkeypatch: pytest.MonkeyPatch) -> None:
    calls = count_expm(monkeypatch)
    plant = Plant(PlantSettings())
    plant.prepare(1e-4)
    before = calls[0]
    for u in MOVES:
        plant.step(u, 1e-4)
    assert calls[0] == before
    lazy = Plant(PlantSettings())  # control: without prepare, moving steps do compute
    lazy.prepare(DT)
    for u in MOVES:
        lazy.step(u, 1e-4)
    assert calls[0] > before


@pytest.mark.parametrize("scale", [1e-3, 0.3, 2.0])
def test_matrix_exponential_matches_scipy(scale: float) -> None:
    rng = np.random.default_rng(3)
    a = rng.standard_normal((5, 11, 11)) * scale
    ours = expm(a)
    for i in range(5):
        ref = scipy.linalg.expm(a[i])
        assert np.abs(ours[i] - ref).max() <= 1e-13 * max(1.0, np.abs(ref).max())


def test_mode_flows_match_scipy() -> None:
    from ecp210.sim.exact import mode_coef

    p = pack(PlantSettings(w1=Perturbation(kind="sine", amplitude=0.3, omega=2.0)))
    table = flows(p, DT)
    for i, mode in enumerate(MODES):
        m = mode_matrix(mode_coef(*mode, p), 0.3, 2.0, 0.0, 1.0) * DT
        assert np.abs(table[i] - scipy.linalg.expm(m)[:4]).max() <= 1e-15


# ---------------------------------------------------------------- closed forms in the gap
def run(p: PlantSettings, us: list[float], seen: list[int] | None = None,
        closed_forms: bool = True) -> np.ndarray:
    """States after each period; ``seen`` gets [periods taken in closed form, periods];
    ``closed_forms=False``: the general event-driven path takes every period."""
    plant = Plant(p)
    if not closed_forms:
        plant.params[DECOUPLES] = 0.0
    out = np.empty((len(us), 4))
    for i, u in enumerate(us):
        plant.step(u, DT)
        s = plant.state
        out[i] = s.x1, s.v1, s.x2, s.v2
    if seen is not None:
        seen[:] = [plant.closed, len(us)]
    return out


CHATTER = [0.0] * 20 + [0.35 if (i // 2) % 2 else -0.33 for i in range(400)] + [0.0] * 380
"""A sliding-mode-like command flipping every 2 ms, then release: cart 1 reverses inside
most periods and finally stops inside one."""


@pytest.mark.parametrize("p", [
    PlantSettings(c=0.05, v2_0=-0.03),
    PlantSettings(c=0.05, v2_0=0.02, sigma01=0.0, sigma02=0.0),
    PlantSettings(c=0.05, v2_0=-0.03, w1=Perturbation(kind="sine", amplitude=0.05, omega=30.0),
                  w2=Perturbation(kind="sine", amplitude=0.04, omega=20.0, phase=1.0)),
    PlantSettings(c=0.05, v2_0=0.03, w2=Perturbation(kind="constant", amplitude=0.02),
                  w1=Perturbation(kind="step", amplitude=-0.05, t0=0.2005)),
    PlantSettings(k=0.0, v2_0=0.03),
])
def test_gap_closed_forms_match_reference_and_general_path(p: PlantSettings) -> None:
    """Both carts free in the gap (cart 1 reversing, cart 2 coasting to a stop): the closed
    forms take almost every period and agree with the 10 µs Moreau–Jean reference (1e-6 m) and
    with the general matrix-exponential/Taylor path (1e-12 m), stops included."""
    seen: list[int] = []
    ours = run(p, CHATTER, seen)
    assert seen[0] >= 0.95 * len(CHATTER)
    ref = run(p.replace(integrator="substep"), CHATTER)
    gen = run(p, CHATTER, closed_forms=False)
    assert np.abs(ours[:, [0, 2]] - ref[:, [0, 2]]).max() < 1e-6
    assert np.abs(ours - gen).max() < 1e-12
    v1 = ours[:, 1]
    assert (np.diff(np.sign(v1[20:420])) != 0).sum() > 100  # reversals
    assert v1[-1] == 0.0 and ours[-1, 3] == 0.0  # both stopped exactly, in the gap
    assert abs(ours[-1, 0] - ours[-1, 2]) < 0.5 * p.c or p.k == 0.0


@pytest.mark.parametrize("sigma", [10.0, 0.0])
def test_coasting_cart_stops_where_the_analytic_solution_says(sigma: float) -> None:
    """``m v' = −σ v − Fc`` from ``v0``: stop at ``x0 + v0 m/σ − Fc τ/σ``,
    ``τ = (m/σ) ln(1 + σ v0/Fc)`` (``m v0²/(2 Fc)`` at ``σ = 0``), then exactly at rest."""
    m, fc, v0 = 1.0, 0.1, 0.05
    p = PlantSettings(c=0.2, m1=m, sigma01=sigma, fc1=fc, v1_0=v0)
    plant = Plant(p)
    for _ in range(600):
        plant.step(0.0, DT)
    if sigma:
        tau = m / sigma * np.log1p(sigma * v0 / fc)
        x_stop = v0 * m / sigma - fc * tau / sigma
    else:
        x_stop = m * v0 ** 2 / (2 * fc)
    assert plant.state.v1 == 0.0
    assert abs(plant.state.x1 - x_stop) < 1e-13
    assert plant.closed == 600
