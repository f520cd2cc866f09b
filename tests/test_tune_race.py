"""``ecp210 tune``'s racing: the objective on some scenarios is a lower bound of the grid's, a
raced candidate that runs the whole grid scores what it scores without racing, a dropped one
at most that, the corners run first, and the best of a raced search is checked on every
scenario (``--no-race``: every candidate on every scenario)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ecp210.rig.cli.main import main
from ecp210.rig.lab.sweep import METRICS, Grid, KernelBlocks

pytest.importorskip("cma")

from ecp210.rig.lab.knobs import candidate, knob_values, knobs_of
from ecp210.rig.lab.objective import INVALID, Objective
from ecp210.rig.lab.tune import (
    Setup,
    base_config,
    evaluate,
    fitness,
    load_state,
    race,
    race_order,
    rounds,
)

SETUP = Setup(grid=Grid.make((4, 2, 1, 1)), duration=1.5, race_first=2, block=3)
"""8 scenarios, 4 of them corners: rounds of 4 and 8."""


def test_the_objective_on_some_scenarios_is_a_lower_bound_of_the_grids() -> None:
    rng = np.random.default_rng(5)
    obj = Objective(u_max=5.0, chattering=100.0)
    for _ in range(200):
        v = rng.uniform(0.0, 1.0, (12, len(METRICS))) * [3, 2e-3, 1, 1, 8, 200, 1, 1]
        v[rng.uniform(size=12) < 0.2, 0] = math.nan  # some never settle
        v[:, METRICS.index("faults")] = rng.uniform(size=12) < 0.1
        full = obj.evaluate(v, 3.0)["f"]
        some = rng.permutation(12)[: rng.integers(1, 12)]
        assert obj.evaluate(v[some], 3.0, of=12)["f"] <= full
    assert obj.evaluate(v, 3.0, of=12) == obj.evaluate(v, 3.0)


def test_racing_runs_the_corners_first_then_the_grid_in_the_seeds_order() -> None:
    order = race_order(SETUP)
    assert sorted(order) == list(range(8))
    k, fc = np.unravel_index(order[:4], SETUP.grid.shape[:2])
    assert set(zip(k.tolist(), fc.tolist(), strict=True)) == {(0, 0), (0, 1), (3, 0), (3, 1)}
    assert rounds(SETUP) == [4, 8]
    assert rounds(Setup(grid=Grid.make()))[0] == 16 and rounds(Setup(grid=Grid.make()))[-1] == 1000
    assert rounds(Setup(grid=SETUP.grid, race=False)) == [8]
    other = Setup(grid=Grid.make((10, 5, 1, 1)), seed=2)
    assert (race_order(other)[4:] != race_order(Setup(grid=other.grid))[4:]).any()


def candidates() -> list:  # type: ignore[type-arg]
    base = base_config(SETUP)
    z0 = np.array([k.coord(v) for k, v in zip(knobs_of(base), knob_values(base), strict=True)])
    rng = np.random.default_rng(3)
    return [
        candidate(base, list(np.clip(z0 + rng.normal(0.0, 0.15, len(z0)), 0.0, 1.0)))
        for _ in range(4)
    ]


def test_a_raced_candidate_scores_its_grid_objective_or_a_lower_bound_of_it() -> None:
    cfgs = [*candidates(), None]
    with KernelBlocks(2) as ex:
        full = evaluate(cfgs, SETUP, ex)
        scores, runs = race(cfgs, SETUP, ex, math.inf)
        dropped, _ = race(cfgs, SETUP, ex, -math.inf)
    # 4 candidates on the corners, the better 2 on the other 4 scenarios
    assert runs == 4 * 4 + 2 * 4
    assert sorted(s["scenarios"] for s in scores[:4]) == [4, 4, 8, 8]
    for s, f in zip(scores, full, strict=True):
        if s["scenarios"] == 8:
            assert s == f
        else:
            assert s["f"] <= f["f"]
    ran = sorted(range(4), key=lambda j: -scores[j]["scenarios"])
    assert max(scores[j]["f"] for j in ran[:2]) <= min(fitness(scores)[j] for j in ran[2:])
    assert scores[4] == full[4] and fitness(scores)[4] == full[4]["f"]
    # none below the bar: every one dropped after the corners
    assert all(s["scenarios"] == 4 for s in dropped[:4])


def test_dropped_candidates_rank_behind_in_the_order_of_their_bounds() -> None:
    """Raised to the floor, all three dropped ones were told 2.0, and CMA-ES stopped on the
    flat fitness (the search from the paper's settings on the whole grid, after 3 of 136
    generations)."""
    scores = [{"f": 2.0, "scenarios": 8}, {"f": 1.2, "scenarios": 4},
              {"f": 0.9, "scenarios": 4}, {"f": 1.5, "scenarios": 4},
              {"f": 0.5, "scenarios": 2}, {"f": INVALID, "scenarios": 8, "rejected": 1}]
    got = fitness(scores)
    assert got[0] == 2.0
    assert 2.0 < got[2] < got[1] < got[3] < got[4] < got[5]  # each round behind the one before
    assert got[1] - got[2] == pytest.approx(0.3) and got[3] - got[2] == pytest.approx(0.6)
    assert got[2] == pytest.approx(2.0) and got[4] == pytest.approx(got[3])
    assert got[5] == INVALID
    assert fitness([{"f": 1.0, "scenarios": 8}, {"f": 3.0, "scenarios": 4}]) == [1.0, 3.0]
    # the shift rounds: 0.5679 + (1.57 - 0.5679) is one ulp below 1.57
    lost = fitness([{"f": 1.57, "scenarios": 1000}, {"f": 0.5679, "scenarios": 16}])
    assert lost[1] > lost[0]
    # wide groups push the shifted bounds past INVALID: a rejected one is still last
    wide = fitness([{"f": f, "scenarios": n} for f, n in
                    ((5, 1000), (2, 64), (600, 64), (3, 16), (500, 16))]
                   + [{"f": INVALID, "scenarios": 1000, "rejected": 1}])
    assert wide[-1] > max(wide[:-1]) > INVALID


@pytest.mark.parametrize("lam", [2, 3, 5, 11])
def test_a_generation_of_one_winner_and_singly_dropped_ones_is_not_flat(lam: int) -> None:
    """cma's flat-fitness test (cma 4.6): the best value equal to the one at three quarters of
    the generation. One candidate ran the grid, each other was dropped alone after its own
    round, every bound below the winner's objective."""
    rng = np.random.default_rng(lam)
    scores = [{"f": 1.5, "scenarios": 1000}] + [
        {"f": float(rng.uniform(0.5, 1.4)), "scenarios": 16 * 2 ** i} for i in range(lam - 1)]
    fvals = sorted(fitness(scores))
    assert fvals[0] < fvals[int(0.75 * lam)]


@pytest.mark.parametrize("race", [True, False])
def test_the_best_of_a_search_is_checked_on_every_scenario(race: bool, tmp_path: Path) -> None:
    out = tmp_path / "t.toml"
    rc = main(
        [
            "tune",
            "--n",
            "4",
            "2",
            "1",
            "1",
            "--duration",
            "1.5",
            "--budget",
            "9",
            "--popsize",
            "4",
            "--sigma",
            "0.3",
            "--race-first",
            "2",
            "--block",
            "3",
            "--out",
            str(out),
            *([] if race else ["--no-race"]),
        ]
    )
    assert rc == 0
    state = load_state(str(out) + ".ckpt")
    setup = state.setup
    assert setup.race is race and state.evals == 9
    base = base_config(setup)
    with KernelBlocks(2) as ex:
        again = evaluate([candidate(base, state.best.z)], setup, ex)[0]
    assert again == state.best.score and again["scenarios"] == 8
    head = out.read_text(encoding="utf-8")
    if race:
        assert state.runs < 9 * 8 and "Racing: rounds of 4, 8 scenarios" in head
    else:
        assert state.runs == 9 * 8 and "Racing: off" in head
