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


def evaluate(configs: Sequence[Config | None], setup: Setup, executor: Executor,
             poll: Callable[[float], None] = lambda f: None) -> list[dict[str, float]]:
    """The objective of each configuration over the grid (``None``: :data:`INVALID`), all
    their blocks mapped at once on ``executor``; ``poll(fraction done)``."""
    grid = setup.grid
    blocks: list[Block] = []
    owner: list[int] = []
    for j, cfg in enumerate(configs):
        if cfg is not None:
            mine = split(cfg, grid, setup.backend, setup.block)
            blocks += mine
            owner += [j] * len(mine)
    total = max(1, sum(b.ticks for b in blocks))
    results = executor.map(blocks, lambda done: poll(done / total)) if blocks else []
    out = []
    for j, cfg in enumerate(configs):
        if cfg is None:
            out.append({"f": INVALID, "worst_settle": math.nan, "failed": grid.size,
                        "worst_error": math.nan,
                        "scenarios": grid.size, "u_max": math.nan, "chattering": math.nan})
            continue
        idx = [i for i, o in enumerate(owner) if o == j]
        values = gather([blocks[i] for i in idx], [results[i] for i in idx], grid.size)
        out.append(setup.objective.evaluate(values, setup.duration))
    return out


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
    return State(setup, es, np.random.get_state(), 1, 0, score, best,
                 [{"generation": 0, "evals": 1, "best": score["f"], "median": score["f"]}])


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
        scores = evaluate(cfgs, setup, executor,
                          lambda frac, ev=ev: bar.update(ev + frac * lam, text()))
        fs = [s["f"] for s in scores]
        state.es.tell(zs, fs)
        state.evals += lam
        state.generation += 1
        state.rng = np.random.get_state()
        i = int(np.argmin(fs))
        improved = fs[i] < state.best.score["f"]
        if improved:
            state.best = Best(zs[i], settings_of(base, zs[i]), scores[i], state.evals)
        state.history.append({"generation": state.generation, "evals": state.evals,
                              "best": state.best.score["f"], "median": float(np.median(fs))})
        if checkpoint is not None:
            _save(state, checkpoint)
        if improved:
            on_best(state)
        bar.update(state.evals, text(), final=True)
    bar.close()
    return state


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
        f"{state.es.popsize}), sigma0 {setup.sigma:g}, start {setup.start!r}.",
        f"# Scenarios: grid {' x '.join(map(str, g.shape))} = {g.size} ({axes}), "
        f"{setup.duration:g} s each, backend {setup.backend or default_backend(base)}.",
        f"# Objective: {setup.objective.doc()}.",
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


