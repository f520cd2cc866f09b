"""Exact path: one-time work up front, own matrix exponential, closed forms in the gap."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

import ecp210.sim.exact as exact
from ecp210.sim.expm import expm
from ecp210.sim.params import Perturbation, PlantSettings
from ecp210.sim.plant import Plant

DT = 1e-3
MOVES = [0.0] * 5 + [0.5] * 30 + [-0.6] * 40 + [3.0] * 80 + [-3.0] * 120 + [0.05] * 30
"""From rest: slip both ways, stop, stick, spring contact on both sides."""


def count_expm(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls = [0]

    def counted(a: np.ndarray) -> np.ndarray:
        calls[0] += 1
        return expm(a)

    monkeypatch.setattr(exact, "expm", counted)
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
    s = exact.ExactStepper(PlantSettings(w1=Perturbation(kind="sine", amplitude=0.3, omega=2.0)))
    for mode in exact.MODES:
        m = s.matrix(mode) * DT
        assert np.abs(expm(m) - scipy.linalg.expm(m)).max() <= 1e-15
