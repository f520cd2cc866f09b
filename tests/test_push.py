"""The push experiment (issue 21): a ``[plant.w2]`` pulse on the settled cart 2, for every
controller of ``ecp210 experiment compare``; the compiled sweep feels it as the single run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ecp210.rig.cli.main import main
from ecp210.rig.lab.experiment import (
    COMPARE,
    COMPARE_EXPERIMENTS,
    EXPERIMENTS,
    PUSH,
    experiment_config,
    run_sil,
    variant_of,
)
from ecp210.rig.lab.figures import error_figure
from ecp210.rig.lab.kernel import trajectories
from ecp210.rig.lab.metrics import BAND, settle_time
from ecp210.rig.lab.report import load_run
from ecp210.sim.plant import Plant

REJECT_WITHIN = 2.5
"""Issue 21: back in the ±0.5 mm band this soon after the push starts (s)."""


def after_push(ticks: dict[str, np.ndarray], t0: float, x2d: float) -> tuple[float, float]:
    """``(peak, back)``: cart 2's largest excursion past ``x2d`` after the push starts at
    ``t0`` (m), and the time from ``t0`` until it is back in ``x2d ± BAND`` for good (s; nan
    if it is not back by the end of the run)."""
    sel = ticks["t"] >= t0 - 1e-9
    t, x2 = ticks["t"][sel], ticks["x2"][sel]
    return float(np.max(x2 - x2d)), settle_time(t, x2, x2d, BAND)


def test_the_push_is_in_compare_only_and_carries_a_free_cart_10_mm() -> None:
    """On its own (no control, the spring cut: k = 0) the push's pulse carries cart 2 10 mm;
    tests/test_sim_plant.py checks the plant's push against the impulse response by hand."""
    assert PUSH in COMPARE_EXPERIMENTS and PUSH not in EXPERIMENTS
    p = experiment_config(PUSH, COMPARE[0], 10.0).plant
    assert p.w2.kind == "pulse" and p.w2.t0 == 5.0
    plant = Plant(p.replace(k=0.0, w2=p.w2.replace(t0=0.0)))
    for _ in range(400):
        plant.step(0.0, 1e-3)
    assert plant.state.v2 == 0.0 and plant.state.x2 == pytest.approx(0.010, abs=3e-4)


@pytest.mark.parametrize("name", ["robust", "lqr"])
def test_the_push_moves_the_settled_cart_about_10_mm_past_the_target(name: str) -> None:
    cfg = experiment_config(PUSH, variant_of(name), 6.0)
    ticks = run_sil(cfg).ticks
    x2d, t0 = cfg.controller.x2d, cfg.plant.w2.t0
    before = ticks["t"] < t0
    assert np.all(np.abs(ticks["x2"][before][-500:] - x2d) < BAND)  # settled first
    peak, _ = after_push(ticks, t0, x2d)
    assert 0.005 < peak < 0.012


@pytest.mark.parametrize("name", ["robust", "tuned"])
def test_push_is_rejected(name: str) -> None:
    """Pushed 10 mm past the target, cart 2 stops on the side cart 1 cannot move it from:
    cart 1 goes round the gap (``geometry = "state"``) and brings it back into the band."""
    cfg = experiment_config(PUSH, variant_of(name), 10.0)
    ticks = run_sil(cfg).ticks
    peak, back = after_push(ticks, cfg.plant.w2.t0, cfg.controller.x2d)
    assert peak > 0.005  # it was pushed
    assert back <= REJECT_WITHIN, f"back in band {back:.3f} s after the push"


def test_the_compiled_sweep_feels_the_push_as_the_single_run() -> None:
    """x2 of every tick within 1e-9 m of the lockstep single run (pushed at 0.6 s), for a
    law whose cart 2 ends elsewhere because of it."""
    cfg = experiment_config(PUSH, variant_of("pd2"), 1.5).with_overrides(
        plant={"w2": {"t0": 0.6}})
    quiet = cfg.with_overrides(plant={"w2": {"kind": "none"}})
    _, x2, _, ends, _ = trajectories(cfg, [cfg.plant, quiet.plant])
    single = run_sil(cfg).ticks["x2"]
    assert ends[0] == len(single)
    assert np.abs(x2[0, :ends[0]] - single).max() <= 1e-9
    assert np.abs(x2[0, :ends[0]] - x2[1, :ends[1]]).max() > 1e-3  # the push acted


def test_the_compare_table_has_the_push_row(tmp_path: Path, capsys: pytest.CaptureFixture
                                            ) -> None:
    out = tmp_path / "cmp"
    assert main(["experiment", "compare", "--experiments", "push", "--controllers", "lqr",
                 "--duration", "5.5", "--out", str(out)]) == 0
    table = (out / "metrics.md").read_text(encoding="utf-8")
    assert "| push | lqr |" in table
    assert "| push | lqr |" in capsys.readouterr().out
    run = load_run(out / "push-lqr.mcap")  # the report shades the push on its time axes
    assert run.pulses() == [("w2", 5.0, pytest.approx(5.05))]
    ax = error_figure([run]).axes[0]
    assert [a.get_gid() for a in ax.patches].count("pulse") == 1
    assert main(["experiment", "paper", "--experiments", "push", "--out", str(out)]) == 2
    assert "--experiments 'push': allowed nominal, perturbed, k105" in capsys.readouterr().err
