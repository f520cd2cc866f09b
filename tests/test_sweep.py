"""``ecp210 experiment sweep``: the scenario grid, and the batched sweep against single runs."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest

from ecp210.errors import ConfigError
from ecp210.rig.lab.experiment import EXPERIMENTS, VARIANTS, experiment_config, run_sil
from ecp210.rig.lab.sweep import (
    METRICS,
    Grid,
    SweepResult,
    plot_heatmaps,
    scenario_plant,
    summary_rows,
    sweep,
)
from ecp210.sim.settings import PlantSettings


def test_default_grid_spans_the_issue_ranges_with_the_nominal_plant_inside() -> None:
    g = Grid.make()
    assert g.size == 1000 and len(g.points()) == 1000
    assert (min(g.k), max(g.k)) == (105.0, 375.0)
    assert min(g.fc) == pytest.approx(0.5) and max(g.fc) == pytest.approx(2.0)
    assert (min(g.w1), max(g.w1)) == (0.0, 0.3)
    assert min(g.m2) == pytest.approx(0.8) and max(g.m2) == pytest.approx(1.2)
    assert 1.0 in g.fc and 0.0 in g.w1 and 1.0 in g.m2
    with pytest.raises(ConfigError, match="4 positive integers"):
        Grid.make((3, 0, 1, 1))


def test_scenario_plant_changes_only_its_axes() -> None:
    base = PlantSettings()
    p = scenario_plant(base, 200.0, 2.0, 0.1, 1.2)
    assert (p.k, p.fc1, p.fc2, p.m2) == (200.0, 0.2, 0.2, pytest.approx(0.72))
    assert (p.w1.kind, p.w1.amplitude, p.w1.omega, p.w1(math.pi / 2)) == ("sine", 0.1, 1.0,
                                                                         0.1)
    assert (p.m1, p.c, p.sigma01, p.sigma02, p.w2.kind) == (1.0, 0.01, 10.0, 17.0, "none")
    assert scenario_plant(base, 375.0, 1.0, 0.0, 1.0) == base


@pytest.mark.parametrize("variant", ["smc-hinf-printed", "pi"])
def test_compiled_sweep_of_three_scenarios_agrees_with_three_single_runs(variant: str) -> None:
    cfg = experiment_config(EXPERIMENTS[0], VARIANTS[variant], 2.0)
    grid = Grid(k=(105.0, 240.0, 375.0), fc=(1.0,), w1=(0.0,), m2=(1.0,))
    res = sweep(cfg, grid, name=variant, backend="", jobs=2, block=2,
                stream=io.StringIO())
    assert res.values.shape == (3, 1, 1, 1, len(METRICS))
    for i, k in enumerate(grid.k):
        single = run_sil(cfg.with_overrides(plant={"k": k})).metrics()
        want = [getattr(single, m) for m in METRICS]
        np.testing.assert_allclose(res.values[i, 0, 0, 0], want, rtol=1e-12, atol=1e-12,
                                   equal_nan=True, err_msg=f"k = {k}")
    # and the runs differ between the scenarios (the grid is not one plant three times)
    assert len({float(v) for v in res.metric("u_rms").ravel()}) == 3


def synthetic(values: dict[str, np.ndarray], grid: Grid) -> SweepResult:
    v = np.zeros((*grid.shape, len(METRICS)))
    for name, a in values.items():
        v[..., METRICS.index(name)] = a
    return SweepResult("synthetic", grid, v, 0.0, "kernel")


def test_pass_counts_and_heat_map(tmp_path: Path) -> None:
    grid = Grid(k=(105.0, 375.0), fc=(0.5, 1.0), w1=(0.0,), m2=(1.0,))
    settle = np.array([[1.0, 3.0], [1.5, np.nan]]).reshape(grid.shape)
    err = np.array([[1e-4, 1e-4], [6e-4, 2e-4]]).reshape(grid.shape)
    faults = np.array([[0, 0], [0, 1]]).reshape(grid.shape)
    res = synthetic({"settle_time": settle, "steady_error": err, "faults": faults}, grid)
    # only (105, 0.5) settles in time with a small error and no fault
    assert res.passed().ravel().tolist() == [True, False, False, False]
    row = summary_rows([res])[0]
    assert (row["pass"], row["faults"], row["never settled"], row["k line"]) == (
        "1/4", 1, 1, "0/2")
    png = plot_heatmaps(res, tmp_path / "h.png")
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_saved_sweeps_are_read_back_and_matched_by_grid(tmp_path: Path) -> None:
    from ecp210.rig.lab.sweep import load_result, load_results

    grid = Grid(k=(105.0, 375.0), fc=(1.0,), w1=(0.0,), m2=(1.0,))
    res = synthetic({"settle_time": np.array([1.0, np.nan]).reshape(grid.shape)}, grid)
    res.duration = 10.0
    res.save(tmp_path / "sweep-a.npz")
    back = load_result(tmp_path / "sweep-a.npz")
    assert (back.name, back.grid, back.duration) == ("synthetic", grid, 10.0)
    np.testing.assert_array_equal(back.values, res.values)
    assert len(load_results(tmp_path, grid, 10.0)) == 1
    assert load_results(tmp_path, grid, 5.0) == []
    assert load_results(tmp_path, Grid.make((3, 1, 1, 1)), 10.0) == []
    (tmp_path / "sweep-bad.npz").write_bytes(b"junk")
    with pytest.raises(ConfigError, match="sweep-bad"):
        load_result(tmp_path / "sweep-bad.npz")


def test_a_sweep_section_gives_any_subset_of_axes(tmp_path: Path) -> None:
    """[sweep] with two axes (k and the encoder noise) and an --axis override: the scenarios
    are their product, each plant carries its values, the map and the summary are written."""
    from ecp210.rig.cli.main import main
    from ecp210.rig.lab.sweep import load_results

    toml = tmp_path / "grid.toml"
    toml.write_text("[sweep]\nk = [105.0, 375.0, 3]\nfc = []\nw1 = []\nm2 = []\n"
                    "noise = [0.0, 4e-6, 2]\n", encoding="utf-8")
    out = tmp_path / "sw"
    code = main(["experiment", "sweep", "--config", "robust", "--grid", str(toml), "--axis",
                 "k=105:375:2", "--duration", "0.5", "--out", str(out)])
    assert code == 0
    grid = Grid(k=(105.0, 375.0), noise=(0.0, 4e-6))
    (res,) = load_results(out, grid, 0.5)
    assert res.values.shape == (2, 2, len(METRICS)) and res.backend == "kernel"
    assert [p.encoder.noise for p in grid.plants(PlantSettings())] == [0.0, 4e-6, 0.0, 4e-6]
    assert (out / "sweep-robust.png").stat().st_size > 0
    assert "| robust | 4 |" in (out / "sweep.md").read_text(encoding="utf-8")


@pytest.mark.parametrize("body, needle", [
    ("[sweep]\nk = [375.0, 105.0, 3]\n", "[sweep] k = [375.0, 105.0, 3]: must be"),
    ("[sweep]\ndelay = [0.0, 1.0, 2]\n", "delay"),
    ("[sweep]\nk = []\nfc = []\nw1 = []\nm2 = []\n", "no axis is swept"),
])
def test_a_bad_sweep_section_is_one_line_and_exit_2(tmp_path: Path, body: str, needle: str,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    from ecp210.rig.cli.main import main

    toml = tmp_path / "grid.toml"
    toml.write_text(body, encoding="utf-8")
    assert main(["experiment", "sweep", "--grid", str(toml), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err


def test_delay_and_setpoint_axes_from_the_command_line(tmp_path: Path) -> None:
    """--axis delay and --axis x2d: each plant carries its delay (the controller's plant
    keys untouched), each scenario its setpoint; the map labels both with units and the
    summary's k line is taken at no delay."""
    from ecp210.rig.cli.main import main
    from ecp210.rig.lab.sweep import ALL_AXES, AXIS_DOC, load_results

    out = tmp_path / "sw"
    code = main(["experiment", "sweep", "--config", "robust", "--axis", "k=105:375:2",
                 "--axis", "fc=off", "--axis", "w1=off", "--axis", "m2=off", "--axis",
                 "delay=0:0.01:2", "--axis", "x2d=0.005:0.02:2", "--duration", "3",
                 "--out", str(out)])
    assert code == 0
    grid = Grid(k=(105.0, 375.0), delay=(0.0, 0.01), x2d=(0.005, 0.02))
    (res,) = load_results(out, grid, 3.0)
    assert res.values.shape == (2, 2, 2, len(METRICS)) and res.backend == "kernel"
    assert [p.delay for p in grid.plants(PlantSettings())] == [0.0, 0.0, 0.01, 0.01] * 2
    assert {p.replace(delay=0.0) for p in grid.plants(PlantSettings(k=375.0))} == {
        PlantSettings(k=105.0), PlantSettings(k=375.0)}
    # no delay: both setpoints reached within the band (measured against their own x2d)
    assert res.passed()[:, 0, :].all()
    row = summary_rows([res])[0]
    assert row["k line"] == "—"  # x2d has no nominal point: the k line is not defined
    assert set(AXIS_DOC) == set(ALL_AXES)
    assert AXIS_DOC["delay"].endswith("(s)") and AXIS_DOC["x2d"].endswith("(m)")
    assert (out / "sweep-robust.png").stat().st_size > 0
    two = Grid(k=(105.0, 375.0), delay=(0.0, 0.01))
    res2 = synthetic({"settle_time": np.array([[1.0, np.nan], [1.5, 1.0]])}, two)
    assert summary_rows([res2])[0]["k line"] == "2/2"  # at delay 0, both k pass
