"""The compiled loop against the single run: every logged state of every tick, and the
kernels run uncompiled (``NUMBA_DISABLE_JIT=1``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from ecp210.errors import ConfigError
from ecp210.rig.lab.experiment import (
    CLASSICAL,
    EXPERIMENTS,
    VARIANTS,
    experiment_config,
    run_sil,
)
from ecp210.rig.lab.kernel import evaluate, trajectories
from ecp210.rig.lab.sweep import (
    METRICS,
    Block,
    Grid,
    run_block,
    scenario_plant,
    split,
    sweep,
)
from ecp210.sim.settings import EncoderSettings, PlantSettings

SAMPLE = [(105.0, 1.0, 0.0, 1.0), (375.0, 2.0, 0.3, 0.8), (240.0, 0.5, 0.1, 1.2),
          (150.0, 1.41, 0.2, 1.0)]
"""(k, Fc factor, w1 amplitude, m2 factor): corners and inner points of the default grid."""


def plants(base: PlantSettings) -> list[PlantSettings]:
    out = [scenario_plant(base, *p) for p in SAMPLE]
    out.append(out[1].replace(encoder=EncoderSettings(noise=2e-6, seed=7)))
    out.append(out[0].replace(integrator="substep", substep=1e-4))
    return out


@pytest.mark.parametrize("variant", ["smc-hinf-printed", "smc-hinf-synth", "hinf", "robust",
                                     "pi", "pd1", "pid1", "pd2"])
@pytest.mark.parametrize("experiment", [0, pytest.param(2, marks=pytest.mark.slow)])
def test_every_logged_state_equals_the_single_run(variant: str, experiment: int) -> None:
    """x1, x2 (as measured) and u (as written) of each tick within 1e-9 m / N of the lockstep
    single run, the run ending at the same tick with the same fault; the scenarios differ."""
    cfg = experiment_config(EXPERIMENTS[experiment], {**VARIANTS, **CLASSICAL}[variant], 1.5)
    ps = plants(cfg.plant)
    x1, x2, u, ends, codes = trajectories(cfg, ps)
    for i, p in enumerate(ps):
        run = run_sil(cfg.with_overrides(plant=p.to_dict()))
        ticks = run.ticks
        n = len(ticks["x1"])
        assert ends[i] == n, f"scenario {i}: {ends[i]} ticks, the single run {n}"
        assert codes[i] == int(ticks["fault"][-1])
        for name, got in (("x1", x1), ("x2", x2), ("u", u)):
            err = np.abs(got[i, :n] - ticks[name]).max()
            assert err <= 1e-9, f"scenario {i}: {name} differs by {err:g}"
    grid_points = len(SAMPLE) + 1  # the substep twin of scenario 0 may round to its counts
    assert len({x2[i, :ends[i]].tobytes() for i in range(grid_points)}) == grid_points


@pytest.mark.parametrize("variant", ["robust", "smc-hinf-printed", "pi", "pd2"])
def test_delays_and_setpoints_of_their_own_equal_the_single_run(variant: str) -> None:
    """Scenarios with an actuation delay and a setpoint of their own: every logged state
    within 1e-9 of the single run of that scenario's configuration ([plant] delay,
    [controller] x2d); the delay and the setpoint each change the run."""
    cfg = experiment_config(EXPERIMENTS[1], {**VARIANTS, **CLASSICAL}[variant], 1.5)
    base = cfg.plant
    cases = [(base, cfg.controller.x2d), (base.replace(delay=0.004), cfg.controller.x2d),
             (base.replace(delay=0.01, k=240.0), 0.005), (base, -0.015),
             (base.replace(delay=0.002), 0.03)]
    ps, goals = [p for p, _ in cases], [x for _, x in cases]
    x1, x2, u, ends, codes = trajectories(cfg, ps, goals)
    for i, (p, goal) in enumerate(cases):
        ticks = run_sil(cfg.with_overrides(plant=p.to_dict(),
                                           controller={"x2d": goal})).ticks
        n = len(ticks["x1"])
        assert ends[i] == n and codes[i] == int(ticks["fault"][-1]), f"scenario {i}"
        for name, got in (("x1", x1), ("x2", x2), ("u", u)):
            err = np.abs(got[i, :n] - ticks[name]).max()
            assert err <= 1e-9, f"scenario {i}: {name} differs by {err:g}"
    assert len({u[i, :ends[i]].tobytes() for i in range(len(cases))}) == len(cases)
    plain = trajectories(cfg, ps[:2])
    for got, want in zip((x1, x2, u), plain[:3], strict=False):
        np.testing.assert_array_equal(got[:2], want)  # the configuration's own x2d: same rows


def test_a_grid_over_delay_and_x2d_agrees_with_the_per_run_path() -> None:
    """The sweep's two back ends over delay × x2d, each scenario measured against its own
    setpoint (robust settles on every one of them without a delay)."""
    cfg = experiment_config(EXPERIMENTS[0], VARIANTS["robust"], 3.0)
    grid = Grid(k=(375.0,), delay=(0.0, 0.01), x2d=(0.005, 0.02))
    got = sweep(cfg, grid, backend="kernel", block=3)
    want = sweep(cfg, grid, backend="runs", block=3)
    np.testing.assert_allclose(got.values, want.values, rtol=1e-12, atol=1e-12,
                               equal_nan=True)
    assert got.values.shape == (1, 2, 2, len(METRICS))
    assert got.passed()[0, 0].all()  # no delay: both setpoints reached and held
    assert (got.metric("steady_error")[0, 0] < 5e-4).all()
    u = got.metric("u_rms")[0]
    assert (u[1] > u[0]).all()  # the delay costs force on either setpoint


def test_a_setpoint_axis_outside_the_travel_window_is_refused_before_running() -> None:
    """Each setpoint of the axis is checked as the scenario's [controller] x2d would be: its
    range, and the [safety] travel windows for both carts (x1d = x2d + c/2 at rest)."""
    cfg = experiment_config(EXPERIMENTS[0], VARIANTS["robust"], 1.0).with_overrides(
        safety={"x1_max": 0.03})
    for points, why in (((0.01, 0.2), r"x2d = 0\.2: must be .*\(m\)"),
                        ((0.01, 0.028), r"x2d = 0\.028: puts cart 1 at x1d = 0\.033.*travel")):
        for backend in ("kernel", "runs"):
            with pytest.raises(ConfigError, match=f"sweep axis x2d: .*{why}") as err:
                split(cfg, Grid(k=(375.0,), x2d=points), backend, 10)
            assert "\n" not in str(err.value)
    with pytest.raises(ConfigError, match="travel"):
        evaluate(cfg, [cfg.plant], x2d=[0.028])
    assert len(split(cfg, Grid(k=(375.0,), x2d=(0.01, 0.02)), "kernel", 10)[0].x2d) == 2


def test_metrics_equal_the_per_run_path() -> None:
    cfg = experiment_config(EXPERIMENTS[1], VARIANTS["robust"], 2.0)
    grid = Grid(k=(105.0, 375.0), fc=(0.5, 2.0), w1=(0.0, 0.3), m2=(1.0,))
    got = sweep(cfg, grid, backend="kernel", jobs=2, block=5).values.reshape(grid.size, -1)
    want = sweep(cfg, grid, backend="runs", jobs=2, block=5).values.reshape(grid.size, -1)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12, equal_nan=True)
    assert got.shape == (grid.size, len(METRICS))


def test_a_block_of_the_grid_is_the_same_rows_as_the_sweep() -> None:
    cfg = experiment_config(EXPERIMENTS[0], VARIANTS["smc-hinf-printed"], 1.0)
    grid = Grid(k=(105.0, 375.0), fc=(1.0, 2.0), w1=(0.0, 0.3), m2=(1.0,))
    whole = sweep(cfg, grid, block=3).values.reshape(grid.size, -1)
    mine = Block("kernel", cfg, 2, tuple(grid.plants(cfg.plant)[2:7]))
    np.testing.assert_array_equal(run_block(mine), whole[2:7])
    assert [b.backend for b in split(cfg, grid, "", 3)] == ["kernel"] * 3


def test_controllers_without_a_kernel_take_the_per_run_path() -> None:
    cfg = experiment_config(EXPERIMENTS[0], CLASSICAL["lqr"], 0.2)
    with pytest.raises(ConfigError, match="no kernel"):
        evaluate(cfg, [cfg.plant])
    with pytest.raises(ConfigError, match="--backend runs"):
        sweep(cfg, Grid.make((1, 1, 1, 1)), backend="kernel")
    assert sweep(cfg, Grid.make((2, 1, 1, 1))).backend == "runs"



def test_a_reference_profile_takes_the_per_run_path() -> None:
    """The compiled loop follows a constant setpoint: a [reference] profile is swept per run
    (measured against where it ends) and refused by the kernel with one line."""
    cfg = experiment_config(EXPERIMENTS[0], VARIANTS["smc-hinf-printed"], 1.0).with_overrides(
        reference={"profile": "0.005@0.5, 0.01@0.5"})
    with pytest.raises(ConfigError, match=r"\[reference\] profile.*--backend runs") as err:
        sweep(cfg, Grid.make((1, 1, 1, 1)), backend="kernel")
    assert "\n" not in str(err.value)
    grid = Grid.make((1, 1, 1, 1))
    res = sweep(cfg, grid)
    assert res.backend == "runs"
    want = run_sil(cfg.with_overrides(plant=grid.plants(cfg.plant)[0].to_dict())).metrics()
    assert res.metric("steady_error").item() == want.steady_error
    assert res.metric("settle_time").item() == want.settle_time


_UNCOMPILED = """
import json, sys
from ecp210.rig.lab.experiment import EXPERIMENTS, VARIANTS, experiment_config
from ecp210.rig.lab.kernel import trajectories
import numba
cfg = experiment_config(EXPERIMENTS[1], VARIANTS["smc-hinf-printed"], 0.3).with_overrides(
    controller={"warmup": 0.0})
x1, x2, u, ends, codes = trajectories(cfg, [cfg.plant, cfg.plant.replace(k=105.0)])
print(json.dumps({"jit": numba.config.DISABLE_JIT, "x2": x2.tolist(), "u": u.tolist()}))
"""


def test_the_kernels_run_uncompiled_with_the_same_result() -> None:
    """NUMBA_DISABLE_JIT=1 (debugging, coverage): the same functions as plain Python give the
    compiled loop's trajectories."""
    outs = []
    for flag in ("1", "0"):
        env = {**os.environ, "NUMBA_DISABLE_JIT": flag}
        run = subprocess.run([sys.executable, "-c", _UNCOMPILED], capture_output=True,
                             text=True, env=env, timeout=600)
        assert run.returncode == 0, run.stderr
        outs.append(json.loads(run.stdout.splitlines()[-1]))
    assert outs[0]["jit"] and not outs[1]["jit"]
    for name in ("x2", "u"):
        a, b = np.array(outs[0][name]), np.array(outs[1][name])
        assert np.abs(a - b).max() <= 1e-12
        assert np.ptp(b[1]) > 0.0  # it moved
