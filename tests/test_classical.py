"""The classical controllers (issue 16, item 4) in SIL, held to what the physics allows.

pd1 / pid1 / pd2 have no integral on x2: at rest the friction of (4) holds the carts wherever
the law's force is below the static friction, so each is checked against that dead band
(computed from the plant's Fc1, Fc2, k and the gain). place / lqr integrate the cart-2 error and
must settle into the ±0.5 mm band. The user class of a ``python:`` type runs through the same
session as ``ecp210.run(controller=...)``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ecp210
from ecp210.control.statefb import discretise, state_feedback_design
from ecp210.errors import ConfigError, DesignError
from ecp210.rig.lab.experiment import CLASSICAL, EXPERIMENTS, experiment_config, run_sil
from ecp210.rig.lab.metrics import BAND, actuator_work, run_metrics

COUNT = 1.0 / 226_000.0
"""One encoder count (m): the resolution of every position the test reads."""


def _run(**controller: object) -> tuple[ecp210.Config, dict[str, np.ndarray]]:
    cfg = ecp210.load_config("paper").with_overrides(controller=controller)
    res = run_sil(cfg)
    assert res.status == "completed", res.message
    return cfg, res.ticks


def _at_rest(ticks: dict[str, np.ndarray]) -> bool:
    """Neither cart moved by more than one count (a reading flickering between two) over the
    last second."""
    last = ticks["t"] >= ticks["t"][-1] - 1.0
    return all(np.ptp(ticks[k][last]) <= 1.5 * COUNT for k in ("x1", "x2"))


@pytest.mark.parametrize("kp", [150.0, 250.0])
def test_pd2_stops_inside_the_friction_dead_band_which_shrinks_with_the_gain(kp: float) -> None:
    cfg, tk = _run(type="pd2", pd2_kp=kp)
    p = cfg.plant
    assert _at_rest(tk)
    # at rest u = kp e2 (no velocity) and both carts static: |u| <= Fc1 + Fc2
    e2 = tk["x2"][-1] - cfg.controller.x2d
    assert abs(e2) <= (p.fc1 + p.fc2) / kp + COUNT


def test_pd1_brings_cart1_to_x1d_within_friction_and_pushes_cart2_there() -> None:
    cfg, tk = _run(type="pd1")
    p, c = cfg.plant, cfg.controller
    x1d = c.x2d + 0.5 * p.c
    assert _at_rest(tk)
    e1 = tk["x1"][-1] - x1d
    assert abs(e1) <= (p.fc1 + p.fc2) / c.pd1_kp + COUNT
    # cart 2 pushed from behind: it rests against the spring, compressed at most Fc2 / k
    assert abs(tk["x2"][-1] - c.x2d) <= abs(e1) + p.fc2 / p.k + COUNT


def test_pid1_removes_the_cart1_error_but_cannot_place_cart2_inside_the_gap() -> None:
    """Cart 1 ends at its x1d = x2d ± c/2; cart 2 wherever the push left it inside the gap,
    except that past the target by more than ``side_band`` cart 1 goes round and pushes it
    back (``geometry = "state"``): it ends within that band of the spring's reach."""
    cfg, tk = _run(type="pid1")
    p, c = cfg.plant, cfg.controller
    assert _at_rest(tk)
    x1d = tk["x1d"][-1]
    assert abs(abs(x1d - c.x2d) - 0.5 * p.c) < 1e-12  # at rest against one side of cart 2
    assert abs(tk["x1"][-1] - x1d) < 0.05e-3
    e2 = (tk["x2"][-1] - c.x2d) * np.sign(x1d - c.x2d)  # > 0: past the target
    assert -p.fc2 / p.k - COUNT <= e2 <= c.side_band + COUNT
    plan = _run(type="pid1", geometry="plan")[1]  # the planned side: cart 2 left in the gap
    assert 0.5e-3 < plan["x2"][-1] - c.x2d <= p.c + p.fc2 / p.k + COUNT


@pytest.mark.parametrize("name", ["place", "lqr", "lqr-observer"])
@pytest.mark.parametrize("experiment", ["nominal", "k105"])
def test_state_feedback_with_integral_reaches_the_setpoint(name: str, experiment: str) -> None:
    exp = {e.name: e for e in EXPERIMENTS}[experiment]
    cfg = experiment_config(exp, CLASSICAL[name], 10.0)
    res = run_sil(cfg)
    assert res.status == "completed", res.message
    m = run_metrics(res.ticks, cfg.controller.x2d)
    assert np.isfinite(m.settle_time) and m.steady_error < BAND
    assert np.isfinite(res.ticks["ehat2"]).all() and np.isfinite(res.ticks["ehat4"]).all()


def test_designs_stabilise_the_linearisation_and_bad_designs_are_design_errors() -> None:
    model = ecp210.load_config("paper").model
    c = ecp210.load_config("paper").controller
    args = dict(place_poles=np.array(c.place_poles), lqr_q=np.array(c.lqr_q), lqr_r=c.lqr_r,
                observer_poles=np.array(c.observer_poles), kf_force=c.kf_force,
                kf_position=c.kf_position)
    for law in ("place", "lqr"):
        for est in ("observer", "kalman"):
            d = state_feedback_design(model, 1e-3, law=law, estimator=est, **args)
            assert np.abs(d.eig_loop).max() < 1.0 and np.abs(d.eig_estimator).max() < 1.0
    # an unforced, undamped engaged model keeps its energy: |eig(Ad)| = 1 for its modes
    Ad, _ = discretise(model.replace(sigma01=0.0, sigma02=0.0), 1e-3)
    assert np.allclose(np.abs(np.linalg.eigvals(Ad)), 1.0)
    with pytest.raises(DesignError, match="place_poles"):
        state_feedback_design(model, 1e-3, law="place", estimator="kalman",
                              **{**args, "place_poles": np.array([-1.0, -2.0, 0.0, -3, -4])})
    with pytest.raises(DesignError, match="lqr_q"):
        state_feedback_design(model, 1e-3, law="lqr", estimator="kalman",
                              **{**args, "lqr_q": np.array([0.0, 0.0, 1.0, 0.0, 0.0])})


@pytest.mark.parametrize(("key", "value"), [
    ("place_poles", [-1.0, -2.0]), ("place_poles", [-1.0, -2.0, 3.0, -4.0, -5.0]),
    ("lqr_q", [1.0, 1.0, 1.0, 1.0, -1.0]), ("sf_estimator", "ekf"), ("pd_umax", 0.0),
    ("type", "python:no colon"), ("type", "pidd"), ("pd3_kp", 1.0),
])
def test_bad_classical_settings_are_one_line_config_errors(key: str, value: object) -> None:
    with pytest.raises(ConfigError, match=key) as err:
        ecp210.load_config("paper").with_overrides(controller={key: value})
    assert "\n" not in str(err.value)


def test_actuator_work_is_force_times_cart1_travel() -> None:
    x1 = np.linspace(0.0, 0.01, 11)             # 1 cm in 10 steps
    u = np.full(11, 2.0)
    assert actuator_work(x1, u) == pytest.approx(2.0 * 0.01)
    assert actuator_work(x1[::-1], -u) == pytest.approx(2.0 * 0.01)


LAW = '''
import math
from ecp210.sample import Output


class Law:
    """PD on cart 2 with its own velocity estimate, configured from the run's config."""

    fields = ("e2",)

    def __init__(self, config):
        self.x2d = config.controller.x2d
        self.prev = None

    def reset(self, sample):
        self.prev = sample

    def step(self, t, sample):
        v = (sample.x2 - self.prev.x2) / max(sample.t - self.prev.t, 1e-4)
        self.prev = sample
        e = self.x2d - sample.x2
        return Output(max(-5.0, min(5.0, 150.0 * e - 5.0 * v)), (e,), math.nan, v)


class NoArgs:
    def step(self, t, sample):
        return 0.0


class Broken:
    def __init__(self):
        raise RuntimeError("no gains")
'''


@pytest.fixture
def user_module(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    (tmp_path / "lablaw.py").write_text(LAW)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "lablaw", raising=False)
    return tmp_path


def test_a_python_type_runs_the_named_class_like_ecp210_run(user_module: Path) -> None:
    cfg, tk = _run(type="python:lablaw:Law")
    p = cfg.plant
    assert _at_rest(tk)
    assert abs(tk["e2"][-1]) <= (p.fc1 + p.fc2) / 150.0 + COUNT
    out = user_module / "run.mcap"
    ecp210.run(cfg.with_overrides(controller={"type": "python:lablaw:NoArgs"}), duration=0.05,
               out=out)
    assert ecp210.read_log(out).meta["controller"] == "NoArgs"


@pytest.mark.parametrize(("spec", "why"), [
    ("python:lablaw_missing:Law", "cannot import 'lablaw_missing'"),
    ("python:lablaw:Nope", "has no class 'Nope'"),
    ("python:lablaw:Broken", "Broken() failed (RuntimeError: no gains)"),
])
def test_a_python_type_that_cannot_be_built_exits_2_before_the_drive(
        user_module: Path, spec: str, why: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "ecp210", "run", "--controller", spec, "--duration", "0.1",
         "--out", ""], capture_output=True, text=True, cwd=user_module,
        env={"PYTHONPATH": str(user_module), "PATH": "/usr/bin:/bin"}, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and why in lines[0] and spec in lines[0]


@pytest.mark.slow
def test_experiment_compare_regenerates_its_table(tmp_path: Path) -> None:
    doc = tmp_path / "report.md"
    doc.write_text("before\n<!-- begin compare-table -->\nold\n<!-- end compare-table -->\n")
    proc = subprocess.run(
        [sys.executable, "-m", "ecp210", "experiment", "compare", "--experiments", "nominal",
         "--controllers", "pd2,lqr", "--duration", "3", "--out", str(tmp_path / "runs"),
         "--docs", str(doc)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    text = doc.read_text()
    assert "old" not in text and text.startswith("before\n")
    table = text.split("<!-- begin compare-table -->\n")[1].split("<!-- end")[0].splitlines()
    assert "peak force (N)" in table[0] and "energy (mJ)" in table[0]
    assert [r.split("|")[2].strip() for r in table[2:]] == ["pd2", "lqr"]
    assert sorted(p.name for p in (tmp_path / "figures").glob("compare-nominal-*.png")) == [
        "compare-nominal-control.png", "compare-nominal-error.png",
        "compare-nominal-positions.png"]
