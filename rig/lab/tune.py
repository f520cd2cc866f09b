"""``ecp210 tune``: CMA-ES over the knobs of the start's law (:mod:`ecp210.rig.lab.knobs`)
against a worst case (:mod:`ecp210.rig.lab.objective`) over a grid of plants, the robustness
sweep's scenarios (:mod:`ecp210.rig.lab.sweep`), on any block executor (local processes or
Dask).

Reproducible: CMA-ES is seeded (``seed`` ≥ 1) and every evaluation is deterministic; the state
(the optimiser, numpy's global generator cma draws from, the best so far) is checkpointed
after every generation, so ``resume`` continues as if never interrupted. The budget counts
candidate evaluations (the start configuration is the first); generations run while a whole
one fits. The best so far is written as a config file (the start's sections, its knobs
changed) with its provenance in the header comments.

Racing (``Setup.race``, on by default; ``ecp210 tune --no-race`` runs every candidate on the
whole grid): a generation's candidates run in rounds of successive halving over the grid's
scenarios in a fixed order (:func:`race_order`: the grid's corners, then the rest in an order
drawn from the seed). The first round is ``race_first`` scenarios (at least the corners), each
round doubles them, the last is the whole grid. After a round a candidate goes on only if it
is among the better half on the scenarios run so far and its objective there, a lower bound of
its objective over the grid (:meth:`~ecp210.rig.lab.objective.Objective.evaluate` with ``of``),
is below the best so far; else it is dropped and the rest of the grid is not run. CMA-ES is
told a dropped candidate's lower bound, shifted with those of the others dropped in the same
round behind every candidate that outlasted them (:func:`fitness`). Only a candidate that
ran every scenario can become the best: the winner is always checked on the whole grid.
"""

from __future__ import annotations

import math
import os
import pickle
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from ecp210.errors import ConfigError
from ecp210.rig.config import Config, dump_config, load_config
from ecp210.rig.lab.experiment import STUDY_SECTIONS, study_config, variant_of
from ecp210.rig.lab.knobs import candidate, knob_values, knobs_of, overrides, settings_of
from ecp210.rig.lab.objective import INVALID, Objective
from ecp210.rig.lab.sweep import (
    Block,
    Executor,
    Grid,
    ProcessBlocks,
    default_backend,
    gather,
    split,
)

INSTALL = "ecp210 tune needs cma: pip install 'ecp210[tune]'"


@dataclass
class Setup:
    """What a search depends on (a resumed search must match it; the budget may grow)."""

    start: str = "robust"
    grid: Grid = field(default_factory=Grid.make)
    """The scenarios' plants (default: the sweep's 1000-scenario grid)."""
    duration: float = 10.0
    seed: int = 1
    sigma: float = 0.1
    popsize: int = 0
    """0: cma's default, 4 + ⌊3 ln(dimension)⌋."""
    backend: str = ""
    block: int = 125
    objective: Objective = field(default_factory=Objective)
    race: bool = True
    """Racing (the module docstring); False: every candidate runs the whole grid."""
    race_first: int = 16
    """Scenarios of racing's first round (at least the grid's corners: 16 on the default grid)."""

    def check(self) -> None:
        if self.seed < 1:
            raise ConfigError(f"tune --seed {self.seed}: must be >= 1 (cma treats 0 as 'random')")
        if not 0.0 < self.sigma <= 1.0:
            raise ConfigError(f"tune --sigma {self.sigma!r}: must be in (0, 1] (normalised "
                              "coordinates)")
        if self.popsize != 0 and self.popsize < 2:
            raise ConfigError(f"tune --popsize {self.popsize}: must be >= 2 (0 = cma's default)")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ConfigError(f"tune --duration {self.duration!r}: must be > 0 s")
        if self.block < 1:
            raise ConfigError(f"tune --block {self.block}: must be >= 1")
        if self.race_first < 1:
            raise ConfigError(f"tune --race-first {self.race_first}: must be >= 1")


@dataclass
class Best:
    """The best candidate so far."""

    z: list[float]
    settings: dict[str, float]
    score: dict[str, float]
    evals: int
    """Evaluations done when it was found."""


@dataclass
class State:
    """The checkpoint: setup, optimiser, numpy's global generator, counters, best so far."""

    setup: Setup
    es: Any
    rng: Any
    evals: int
    generation: int
    start_score: dict[str, float]
    best: Best
    history: list[dict[str, float]]
    runs: int = 0
    """Scenario runs done (a candidate over the whole grid is ``grid.size`` of them)."""


def _cma() -> Any:
    try:
        import cma
    except ImportError:
        raise ConfigError(INSTALL) from None
    return cma


def base_config(setup: Setup) -> Config:
    """The start's configuration, ``duration`` long: the nominal experiment with what the
    start's file writes (its plant the grid's base, its model, its reference:
    :func:`~ecp210.rig.lab.experiment.study_config`)."""
    return study_config(variant_of(setup.start), setup.duration)


def _invalid(n: int) -> dict[str, float]:
    """The score of a candidate the configuration rejects, on a grid of ``n``."""
    return {"f": INVALID, "worst_settle": math.nan, "failed": n, "worst_error": math.nan,
            "scenarios": n, "u_max": math.nan, "chattering": math.nan, "rejected": 1}


def metrics_of(configs: Sequence[Config | None], setup: Setup, executor: Executor,
               scenarios: Sequence[int] | None = None,
               poll: Callable[[float], None] = lambda f: None) -> list[np.ndarray | None]:
    """The metrics of each configuration (``None``: not run) on the grid's ``scenarios``
    (indices, rows in that order; ``None``: all), all their blocks mapped at once on
    ``executor``; ``poll(fraction done)``."""
    n = setup.grid.size if scenarios is None else len(scenarios)
    blocks: list[Block] = []
    owner: list[int] = []
    for j, cfg in enumerate(configs):
        if cfg is not None and n:
            mine = split(cfg, setup.grid, setup.backend, setup.block, scenarios)
            blocks += mine
            owner += [j] * len(mine)
    total = max(1, sum(b.ticks for b in blocks))
    results = executor.map(blocks, lambda done: poll(done / total)) if blocks else []
    out: list[np.ndarray | None] = []
    for j, cfg in enumerate(configs):
        idx = [i for i, o in enumerate(owner) if o == j]
        out.append(None if cfg is None else
                   gather([blocks[i] for i in idx], [results[i] for i in idx], n))
    return out


def evaluate(configs: Sequence[Config | None], setup: Setup, executor: Executor,
             poll: Callable[[float], None] = lambda f: None) -> list[dict[str, float]]:
    """The objective of each configuration over the whole grid (``None``: :data:`INVALID`),
    all their blocks mapped at once on ``executor``; ``poll(fraction done)``."""
    n = setup.grid.size
    return [_invalid(n) if v is None else setup.objective.evaluate(v, setup.duration)
            for v in metrics_of(configs, setup, executor, poll=poll)]


def race_order(setup: Setup) -> np.ndarray:
    """The grid's scenario indices in racing's order: the corners (every axis at an end), then
    the others in an order drawn from ``setup.seed`` (its own generator: numpy's global one,
    cma's, is left alone)."""
    shape = setup.grid.shape
    ends = [sorted({0, n - 1}) for n in shape]
    corners = np.unique(np.ravel_multi_index(np.array(np.meshgrid(*ends, indexing="ij"))
                                             .reshape(len(shape), -1), shape))
    rest = np.setdiff1d(np.arange(setup.grid.size), corners)
    return np.concatenate([corners, np.random.default_rng(setup.seed).permutation(rest)])


def rounds(setup: Setup) -> list[int]:
    """How many scenarios of :func:`race_order` have run after each round of racing: the
    first ``race_first`` (at least the corners), doubling, the whole grid last (one round,
    the whole grid, without racing)."""
    n = setup.grid.size
    if not setup.race:
        return [n]
    corners = math.prod(min(2, m) for m in setup.grid.shape)
    out = [min(n, max(setup.race_first, corners))]
    while out[-1] < n:
        out.append(min(n, 2 * out[-1]))
    return out


def race(configs: Sequence[Config | None], setup: Setup, executor: Executor, bar: float,
         poll: Callable[[float], None] = lambda f: None) -> tuple[list[dict[str, float]], int]:
    """Race the configurations (``None``: :data:`INVALID`) over the grid, dropping after each
    round of :func:`rounds` those not in the better half or whose lower bound is not below
    ``bar`` (the best objective so far); returns each one's score (over the whole grid for
    those that ran it, ``scenarios`` = the grid's size; else the lower bound on the scenarios it
    ran, ``scenarios`` = how many) and the scenario runs done. ``poll(fraction done)``."""
    n = setup.grid.size
    order = race_order(setup)
    steps = rounds(setup)
    values: list[np.ndarray | None] = [None] * len(configs)
    scores = [_invalid(n) if c is None else {} for c in configs]
    alive = [j for j, c in enumerate(configs) if c is not None]
    done, runs = 0, 0
    for r, upto in enumerate(steps):
        if not alive:
            break
        new = metrics_of([configs[j] for j in alive], setup, executor, order[done:upto],
                         lambda f, r=r: poll((r + f) / len(steps)))
        for j, v in zip(alive, new, strict=True):
            values[j] = v if values[j] is None else np.concatenate([values[j], v])
            scores[j] = setup.objective.evaluate(values[j], setup.duration, of=n)
        runs += len(alive) * (upto - done)
        done = upto
        if upto < n:
            ranked = sorted(alive, key=lambda j: scores[j]["f"])
            alive = [j for j in ranked[:math.ceil(len(ranked) / 2)] if scores[j]["f"] < bar]
    return scores, runs


def racing(setup: Setup) -> str:
    """How the search raced its candidates, in one phrase (for the provenance)."""
    if not setup.race:
        return "off (every candidate on the whole grid)"
    return (f"rounds of {', '.join(map(str, rounds(setup)))} scenarios (corners first, the "
            f"rest in the order of seed {setup.seed}), the better half below the best going on")


def fitness(scores: Sequence[dict[str, float]]) -> list[float]:
    """What CMA-ES is told of raced candidates: the objective of those that ran the most
    scenarios; the lower bounds of the candidates dropped after one round, shifted together
    (their order kept) so that the least of them is just behind every candidate that ran
    more scenarios, when it is not already; a rejected candidate (:data:`INVALID`) just
    behind all of those.

    A shift, not each bound raised to the floor: raised, the dropped candidates were all told
    the same value, and CMA-ES stops on a flat fitness (``tolflatfitness``: its best value and
    the one at three quarters of the generation equal in two generations in a row), which a
    search from the paper's settings on the whole grid did after 3 of 136 generations. "Just
    behind" is one ulp: a tie with the floor chained over the rounds would still make a small
    generation flat."""
    out = [s["f"] for s in scores]
    ran = [j for j, s in enumerate(scores) if not s.get("rejected")]
    floor = -math.inf
    for n in sorted({scores[j]["scenarios"] for j in ran}, reverse=True):
        mine = [j for j in ran if scores[j]["scenarios"] == n]
        if floor > -math.inf:
            shift = max(0.0, floor - min(out[j] for j in mine))
            behind = math.nextafter(floor, math.inf)
            for j in mine:
                out[j] = max(out[j] + shift, behind)
        floor = max(floor, *(out[j] for j in mine))
    last = max(INVALID, math.nextafter(floor, math.inf))
    return [last if s.get("rejected") else f for s, f in zip(scores, out, strict=True)]


def _save(state: State, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(pickle.dumps(state))
    os.replace(tmp, path)


def load_state(path: str | Path) -> State:
    """A checkpoint written by :func:`tune`."""
    try:
        state = pickle.loads(Path(path).read_bytes())
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError) as exc:
        raise ConfigError(f"tune checkpoint {str(path)!r}: cannot read: {exc}") from None
    if not isinstance(state, State):
        raise ConfigError(f"tune checkpoint {str(path)!r}: not an ecp210 tune checkpoint")
    return state


def start_state(setup: Setup, executor: Executor) -> State:
    """Evaluate the start configuration and set up CMA-ES there."""
    cma = _cma()
    setup.check()
    base = base_config(setup)
    z0 = [k.coord(v) for k, v in zip(knobs_of(base), knob_values(base), strict=True)]
    opts = {"bounds": [0.0, 1.0], "seed": setup.seed, "verbose": -9}
    if setup.popsize:
        opts["popsize"] = setup.popsize
    es = cma.CMAEvolutionStrategy(z0, setup.sigma, opts)
    try:
        cfg0: Config | None = candidate(base, z0)
    except ConfigError:
        cfg0 = None
    score = evaluate([cfg0], setup, executor)[0]
    best = Best(z0, settings_of(base, z0), score, 1)
    n = setup.grid.size
    return State(setup, es, np.random.get_state(), 1, 0, score, best,
                 [{"generation": 0, "evals": 1, "best": score["f"], "median": score["f"],
                   "runs": n}], n)


def run(state: State, budget: int, executor: Executor, *, checkpoint: Path | None = None,
        on_best: Callable[[State], None] = lambda s: None,
        stream: TextIO | None = None) -> State:
    """Run generations of ``state`` while one fits in ``budget`` evaluations (and cma does not
    stop), checkpointing after each."""
    from ecp210.rig.lab.progress import ProgressLine

    setup = state.setup
    base = base_config(setup)
    lam = state.es.popsize
    bar = ProgressLine(budget, stream)
    np.random.set_state(state.rng)

    def text() -> str:
        return (f"tune gen {state.generation} evals {state.evals}/{budget} best "
                f"{state.best.score['f']:.4g} (start {state.start_score['f']:.4g})")

    bar.update(state.evals, text(), final=True)
    while state.evals + lam <= budget and not state.es.stop():
        zs = [list(map(float, z)) for z in state.es.ask()]
        cfgs: list[Config | None] = []
        for z in zs:
            try:
                cfgs.append(candidate(base, z))
            except ConfigError:
                cfgs.append(None)
        ev = state.evals
        scores, runs = race(cfgs, setup, executor, state.best.score["f"],
                            lambda frac, ev=ev: bar.update(ev + frac * lam, text()))
        fs = fitness(scores)
        state.es.tell(zs, fs)
        state.evals += lam
        state.runs += runs
        state.generation += 1
        state.rng = np.random.get_state()
        whole = [j for j, s in enumerate(scores) if s["scenarios"] == setup.grid.size]
        i = min(whole, key=lambda j: fs[j]) if whole else -1
        improved = i >= 0 and fs[i] < state.best.score["f"]
        if improved:
            state.best = Best(zs[i], settings_of(base, zs[i]), scores[i], state.evals)
        state.history.append({"generation": state.generation, "evals": state.evals,
                              "best": state.best.score["f"], "median": float(np.median(fs)),
                              "runs": state.runs})
        if checkpoint is not None:
            _save(state, checkpoint)
        if improved:
            on_best(state)
        bar.update(state.evals, text(), final=True)
    bar.close()
    return state


def stopped(state: State, budget: int) -> str:
    """Why the search ended before ``budget`` allowed another generation, in one phrase
    (``""``: it did not, or was interrupted): CMA-ES's own termination criteria."""
    if state.evals + state.es.popsize > budget:
        return ""
    why = state.es.stop()
    return f"CMA-ES stopped it ({', '.join(map(str, why))})" if why else ""


def tuned_toml(state: State, budget: int, command: str = "") -> str:
    """The best candidate as a config file (the sections the start writes, its controller
    sections changed on the knobs only, like configs/robust.toml) with its provenance in the
    header comments."""
    import cma

    setup, best = state.setup, state.best
    base = base_config(setup)
    sections = variant_of(setup.start).sections(STUDY_SECTIONS)
    for name, keys in overrides(base, best.z).items():
        sec = sections.setdefault(name, {})
        for key, v in keys.items():  # a law's own table keeps its other keys
            sec[key] = {**sec.get(key, {}), **v} if isinstance(v, dict) else v
    g = setup.grid
    axes = ", ".join(f"{a} {min(v):.3g}-{max(v):.3g}" for a, v in g.axes)
    s = best.score
    head = [
        f"# Tuned by `ecp210 tune` (CMA-ES, cma {cma.__version__}): seed {setup.seed}, budget "
        f"{budget} evaluations ({state.evals} done, {state.generation} generations of "
        f"{state.es.popsize}{'; ' + end if (end := stopped(state, budget)) else ''}), sigma0 "
        f"{setup.sigma:g}, start {setup.start!r}.",
        f"# Scenarios: grid {' x '.join(map(str, g.shape))} = {g.size} ({axes}), "
        f"{setup.duration:g} s each, backend {setup.backend or default_backend(base)}.",
        f"# Objective: {setup.objective.doc()}.",
        f"# Racing: {racing(setup)}; {state.runs} scenario runs ("
        f"{state.runs / (state.evals * g.size):.3g} of every candidate on every scenario); "
        f"the best checked on all {g.size} scenarios.",
        f"# Best f = {s['f']:.6g} at evaluation {best.evals}: worst settle "
        f"{s['worst_settle']:.4g} s, {s['failed']}/{s['scenarios']} scenarios failed, peak |u| "
        f"{s['u_max']:.4g} N, chattering {s['chattering']:.4g} N/s; start f = "
        f"{state.start_score['f']:.6g}.",
    ]
    if command:
        head.append(f"# Command: {command}")
    return "\n".join(head) + "\n\n" + dump_config(sections)


def write_tuned(state: State, budget: int, path: str | Path, command: str = "") -> Path:
    """Write :func:`tuned_toml` to ``path`` and check that it loads as a config."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(tuned_toml(state, budget, command), encoding="utf-8")
    load_config(tmp)
    os.replace(tmp, path)
    return path


def tune(setup: Setup, budget: int, out: str | Path, *, executor: Executor | None = None,
         checkpoint: str | Path | None = None, resume: bool = False, command: str = "",
         stream: TextIO | None = None) -> State:
    """Search (or resume the search in ``checkpoint``) up to ``budget`` evaluations; the best
    so far is written to ``out`` whenever it improves, and at the end."""
    executor = executor if executor is not None else ProcessBlocks(2)
    ck = Path(checkpoint) if checkpoint else Path(str(out) + ".ckpt")
    _cma()
    if resume:
        state = load_state(ck)
        saved, now = asdict(state.setup), asdict(setup)
        if saved != now:
            diff = ", ".join(f"{k} = {saved[k]!r}" for k in now if saved[k] != now[k])
            raise ConfigError(f"tune --resume: {ck} was made with other settings (saved: "
                              f"{diff}); repeat its options, only --budget may change")
    else:
        setup.check()
        if budget < 1:
            raise ConfigError(f"tune --budget {budget}: must be >= 1")
        state = start_state(setup, executor)
        _save(state, ck)
    write_tuned(state, budget, out, command)
    state = run(state, budget, executor, checkpoint=ck,
                on_best=lambda s: write_tuned(s, budget, out, command), stream=stream)
    write_tuned(state, budget, out, command)
    return state


