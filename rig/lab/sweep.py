"""Robustness map: batched SIL over a grid of plants, the model fixed (``ecp210 experiment sweep``).

Grid axes (plant side only; the controller's ``[model]`` stays that of its configuration,
Table 1): spring ``k`` ∈ [105, 375] N/m, a common factor ``fc`` ∈ [0.5, 2] on Fc1 and Fc2
(log-spaced), the amplitude ``w1`` ∈ [0, 0.3] N of the sine perturbation (48) (ω = 1 rad/s) and
a factor ``m2`` ∈ [0.8, 1.2] on the cart-2 mass. Scenario ``i`` is the C-order index over
``(k, fc, w1, m2)``.

Back ends:

- ``batch``: the scenarios of a block share one :class:`ecp210.sim.batch.BatchPlant`; each
  scenario is a session of the one builder (:func:`ecp210.rig.session.build`: its controller,
  safety supervisor and ``sim://`` driver), so the law, the sensor/actuator path and the safety
  filter are the very code of a single run (no second copy of the law). Each ``sim://`` driver
  is given a :class:`BatchSlot` as its plant's stepper (backend option ``stepper``): the
  firmware's lockstep step records the held force, the batch then advances every scenario at
  once.
- ``runs``: one :func:`ecp210.rig.lab.experiment.run_sil` per scenario (the single-run path).

The scenarios go out in :class:`Block` s, each a pure function of (configuration, block of
scenarios) -> metrics (:func:`run_block`), to an :class:`Executor`: ``jobs`` local worker
processes (:class:`ProcessBlocks`) or a Dask cluster (:mod:`ecp210.rig.lab.cluster`); the
results are gathered by scenario index (:func:`gather`). A progress bar counts scenario-ticks.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TextIO

import numpy as np

from ecp210.errors import ConfigError
from ecp210.rig.config import Config
from ecp210.rig.lab.metrics import run_metrics
from ecp210.sim.settings import Perturbation, PlantSettings

AXES = ("k", "fc", "w1", "m2")
AXIS_DOC = {"k": "plant spring k (N/m)", "fc": "Fc1, Fc2 factor", "w1": "w1 amplitude (N)",
            "m2": "m2 factor"}
DEFAULT_N = (10, 5, 4, 5)
"""Points per axis: 1000 scenarios; every axis but k contains its nominal value."""
METRICS = ("settle_time", "steady_error", "overshoot", "u_rms", "u_max", "chattering",
           "time_stuck", "faults")
SETTLE_LIMIT = 2.0
"""A scenario passes when x2 stays within ±0.5 mm of x2d from at most this time on (s)."""


@dataclass(frozen=True)
class Grid:
    """The scenario grid (see the module docstring)."""

    k: tuple[float, ...]
    fc: tuple[float, ...]
    w1: tuple[float, ...]
    m2: tuple[float, ...]

    @classmethod
    def make(cls, n: Sequence[int] = DEFAULT_N, *, k: tuple[float, float] = (105.0, 375.0),
             fc: tuple[float, float] = (0.5, 2.0), w1: tuple[float, float] = (0.0, 0.3),
             m2: tuple[float, float] = (0.8, 1.2)) -> Grid:
        """``n`` points per axis (k, fc, w1, m2); one point gives the nominal value
        (the lower k bound for k)."""
        if len(n) != 4 or any(int(v) != v or v < 1 for v in n):
            raise ConfigError(f"sweep --n {list(n)}: give 4 positive integers (points of "
                              f"{', '.join(AXES)})")
        nk, nf, nw, nm = (int(v) for v in n)

        def lin(lo: float, hi: float, m: int, nominal: float) -> tuple[float, ...]:
            return (nominal,) if m == 1 else tuple(float(x) for x in np.linspace(lo, hi, m))

        fcs = (1.0,) if nf == 1 else tuple(float(x) for x in np.geomspace(fc[0], fc[1], nf))
        return cls(lin(*k, nk, k[0]), fcs, lin(*w1, nw, 0.0), lin(*m2, nm, 1.0))

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return (len(self.k), len(self.fc), len(self.w1), len(self.m2))

    @property
    def size(self) -> int:
        return math.prod(self.shape)

    def axis(self, name: str) -> tuple[float, ...]:
        return getattr(self, name)

    def points(self) -> list[tuple[float, float, float, float]]:
        """(k, fc, w1, m2) of every scenario, C order."""
        return [(k, f, w, m) for k in self.k for f in self.fc for w in self.w1 for m in self.m2]

    def plants(self, base: PlantSettings) -> list[PlantSettings]:
        """The plant of every scenario, from ``base`` (its other keys kept)."""
        return [scenario_plant(base, *p) for p in self.points()]


def scenario_plant(base: PlantSettings, k: float, fc: float, w1: float, m2: float
                   ) -> PlantSettings:
    """``base`` with spring ``k``, Fc1/Fc2 × ``fc``, w1 = ``w1`` sin(t) N, m2 × ``m2``."""
    wave = (Perturbation(kind="sine", amplitude=w1, omega=1.0) if w1 else Perturbation())
    return base.replace(k=float(k), fc1=base.fc1 * fc, fc2=base.fc2 * fc, m2=base.m2 * m2,
                        w1=wave)


class BatchSlot:
    """Stands in for one scenario's scalar :class:`~ecp210.sim.plant.Plant` inside its
    firmware: ``step`` records the held force (the batch advances later), ``state`` shows the
    batch's positions of this scenario."""

    def __init__(self, forces: np.ndarray, i: int, period: float) -> None:
        from ecp210.sim.plant import PlantState

        self.forces, self.i, self.period = forces, i, period
        self.state = PlantState()

    def step(self, u: float, dt: float) -> None:
        if not math.isclose(dt, self.period, rel_tol=1e-9, abs_tol=1e-12):
            raise ConfigError(f"batch sweep: scenario {self.i} stepped by {dt!r} s, not one "
                              f"period ({self.period!r} s); the batch runs lockstep only")
        self.forces[self.i] = u
        self.state.t += dt


def run_batch(cfg: Config, plants: Sequence[PlantSettings], progress: Any = None
              ) -> np.ndarray:
    """Metrics (rows: scenarios, columns: :data:`METRICS`) of ``cfg``'s controller on each plant,
    all plants stepped together by one BatchPlant (see the module docstring)."""
    from ecp210.drivers import open_driver
    from ecp210.rig.session import build
    from ecp210.sim.batch import BatchPlant

    period, n_ticks = cfg.loop.period, max(1, round(cfg.loop.duration / cfg.loop.period))
    nb = len(plants)
    batch = BatchPlant(plants)
    forces = np.zeros(nb)
    cfg = cfg.with_overrides(driver={"url": "sim://"}, loop={"clock": "lockstep"})
    slots, drivers, ctrls, safeties = [], [], [], []
    try:
        for i, p in enumerate(plants):
            slot = BatchSlot(forces, i, period)
            slot.state.x1, slot.state.x2 = float(batch.x1[i]), float(batch.x2[i])
            driver = open_driver("sim://", settings=cfg.driver, period=period, plant=p,
                                 lockstep=True, stepper=slot)
            session = build(cfg, driver=driver, telemetry=None)
            slots.append(slot)
            drivers.append(session.driver)
            ctrls.append(session.controller)
            safeties.append(session.safety)
    except BaseException:
        for drv in drivers:
            drv.close()
        raise
    rec = np.zeros((4, nb, n_ticks))
    ends = np.full(nb, n_ticks)
    live = list(range(nb))
    timeout = cfg.driver.read_timeout
    try:
        for k in range(n_ticks):
            t = k * period
            for i in live:
                drv = drivers[i]
                sample = drv.read(timeout)
                if k == 0:
                    ctrls[i].reset(sample)
                out = ctrls[i].step(t, sample)
                saf = safeties[i]
                u = saf.filter(sample, out.u, out.signals, out.v1, out.v2)
                drv.write(u)
                rec[0, i, k], rec[1, i, k], rec[2, i, k] = sample.x1, sample.x2, u
                rec[3, i, k] = saf.code
                if saf.code:
                    ends[i] = k + 1
                    forces[i] = 0.0
            live = [i for i in live if ends[i] == n_ticks]
            batch.step(forces, period)
            x1, x2 = batch.x1, batch.x2
            for i in live:
                st = slots[i].state
                st.x1, st.x2 = float(x1[i]), float(x2[i])
            if progress is not None and k % 100 == 99:
                progress(100 * nb)
    finally:
        for drv in drivers:
            drv.close()
    if progress is not None:
        progress((n_ticks % 100) * nb)
    t = np.arange(n_ticks) * period
    seq = np.arange(n_ticks)
    out = np.empty((nb, len(METRICS)))
    x2d = cfg.setpoints().final.x2d  # [controller] x2d, or where a [reference] profile ends
    for i in range(nb):
        e = ends[i]
        m = run_metrics({"t": t[:e], "x1": rec[0, i, :e], "x2": rec[1, i, :e],
                         "u": rec[2, i, :e], "fault": rec[3, i, :e], "seq": seq[:e]}, x2d)
        out[i] = [getattr(m, f) for f in METRICS]
    return out


def run_single(cfg: Config, plants: Sequence[PlantSettings], progress: Any = None
               ) -> np.ndarray:
    """Like :func:`run_batch`, one :func:`~ecp210.rig.lab.experiment.run_sil` per plant."""
    from ecp210.rig.lab.experiment import run_sil

    out = np.empty((len(plants), len(METRICS)))
    for i, p in enumerate(plants):
        m = run_sil(cfg.with_overrides(plant=p.to_dict())).metrics()
        out[i] = [getattr(m, f) for f in METRICS]
        if progress is not None:
            progress(round(cfg.loop.duration / cfg.loop.period))
    return out


BACKENDS = {"batch": run_batch, "runs": run_single}

@dataclass(frozen=True)
class Block:
    """Scenarios ``first``, ``first + 1``, ... of a grid (their plants) for one configuration
    and back end: the unit of work an executor ships (:func:`run_block` of it is a pure
    function of the block)."""

    backend: str
    cfg: Config
    first: int
    plants: tuple[PlantSettings, ...]

    @property
    def ticks(self) -> int:
        """Scenario-ticks of the block (what the progress bar counts)."""
        return len(self.plants) * max(1, round(self.cfg.loop.duration / self.cfg.loop.period))


def run_block(block: Block, progress: Any = None) -> np.ndarray:
    """Metrics of the block's scenarios (rows, in order; columns :data:`METRICS`)."""
    return BACKENDS[block.backend](block.cfg, list(block.plants), progress)


def split(cfg: Config, grid: Grid, backend: str, size: int) -> list[Block]:
    """``grid``'s scenarios (plants from ``cfg.plant``) in blocks of ``size``."""
    plants = grid.plants(cfg.plant)
    return [Block(backend, cfg, i, tuple(plants[i:i + size])) for i in range(0, len(plants), size)]


def gather(blocks: Sequence[Block], results: Sequence[np.ndarray], n: int) -> np.ndarray:
    """The metrics of ``n`` scenarios from the blocks' results; raises RuntimeError unless
    every scenario index came back exactly once."""
    values = np.full((n, len(METRICS)), np.nan)
    seen = np.zeros(n, dtype=int)
    for b, r in zip(blocks, results, strict=True):
        if np.shape(r) != (len(b.plants), len(METRICS)):
            raise RuntimeError(f"sweep: block at scenario {b.first} returned shape "
                               f"{np.shape(r)}, not {(len(b.plants), len(METRICS))}")
        values[b.first:b.first + len(b.plants)] = r
        seen[b.first:b.first + len(b.plants)] += 1
    if (seen != 1).any():
        lost, twice = np.flatnonzero(seen == 0), np.flatnonzero(seen > 1)
        raise RuntimeError(f"sweep: scenarios {lost.tolist()} missing, {twice.tolist()} "
                           "more than once")
    return values


class Executor(Protocol):
    """Maps :func:`run_block` over blocks (:class:`ProcessBlocks` here,
    :class:`ecp210.rig.lab.cluster.DaskBlocks` on Dask)."""

    label: str
    """For the progress line, e.g. ``2 jobs``."""

    def map(self, blocks: Sequence[Block], poll: Callable[[int], None]) -> list[np.ndarray]:
        """The results of the blocks, in their order; ``poll(scenario-ticks done)`` now and
        then."""
        ...


_counter: Any = None


def _init(counter: Any) -> None:
    global _counter
    _counter = counter


def _count(n: int) -> None:
    with _counter.get_lock():
        _counter.value += n


def _block(block: Block) -> np.ndarray:
    return run_block(block, _count)


class ProcessBlocks:
    """Blocks in ``jobs`` forked worker processes of this machine: a pool per :meth:`map`, or
    one for the whole ``with ProcessBlocks(jobs) as ex:`` block."""

    def __init__(self, jobs: int = 2) -> None:
        if jobs < 1:
            raise ConfigError(f"sweep: jobs = {jobs}: must be >= 1")
        self.jobs = jobs
        self.label = f"{jobs} jobs"
        self._pool: tuple[ProcessPoolExecutor, Any] | None = None

    def _open(self) -> tuple[ProcessPoolExecutor, Any]:
        ctx = mp.get_context("fork")
        counter = ctx.Value("q", 0)
        return ProcessPoolExecutor(self.jobs, mp_context=ctx, initializer=_init,
                                   initargs=(counter,)), counter

    def __enter__(self) -> ProcessBlocks:
        self._pool = self._open()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool[0].shutdown(cancel_futures=True)
            self._pool = None

    def map(self, blocks: Sequence[Block], poll: Callable[[int], None]) -> list[np.ndarray]:
        ex, counter = self._pool or self._open()
        counter.value = 0
        try:
            futures = [ex.submit(_block, b) for b in blocks]
            pending = set(futures)
            while pending:
                _, pending = wait(pending, timeout=0.5)
                poll(counter.value)
            return [f.result() for f in futures]
        except BaseException:  # Ctrl-C: do not run the queued blocks first
            ex.shutdown(wait=False, cancel_futures=True)
            self._pool = None
            raise
        finally:
            if self._pool is None:
                ex.shutdown()


def default_backend() -> str:
    """``batch`` when :mod:`ecp210.sim.batch` is importable, else ``runs``."""
    try:
        from ecp210.sim.batch import BatchPlant  # noqa: F401
    except ImportError:
        return "runs"
    return "batch"


@dataclass
class SweepResult:
    """Metrics of one controller variant over the grid."""

    name: str
    grid: Grid
    values: np.ndarray
    """Shape ``grid.shape + (len(METRICS),)``."""
    wall: float
    backend: str

    def metric(self, name: str) -> np.ndarray:
        return self.values[..., METRICS.index(name)]

    def passed(self, band: float = 5e-4, settle: float = SETTLE_LIMIT) -> np.ndarray:
        """Settled (into ±0.5 mm, for good) by ``settle`` s, steady error within the band and
        no fault."""
        st, err = self.metric("settle_time"), self.metric("steady_error")
        with np.errstate(invalid="ignore"):
            return (st <= settle) & (err <= band) & (self.metric("faults") == 0)

    duration: float = 0.0
    """Length of each scenario (s)."""

    def save(self, path: str | Path) -> Path:
        """Write the metrics, the grid and how they were made (``.npz``)."""
        path = Path(path)
        np.savez_compressed(path, values=self.values, metrics=np.array(METRICS),
                            name=self.name, wall=self.wall, backend=self.backend,
                            duration=self.duration,
                            **{a: np.array(self.grid.axis(a)) for a in AXES})
        return path


def load_result(path: str | Path) -> SweepResult:
    """A :meth:`SweepResult.save` file read back; other layouts raise ConfigError."""
    try:
        with np.load(path) as d:
            if tuple(str(m) for m in d["metrics"]) != METRICS:
                raise ConfigError(f"sweep file {str(path)!r}: metrics {list(d['metrics'])} "
                                  f"are not {list(METRICS)}")
            grid = Grid(*(tuple(float(v) for v in d[a]) for a in AXES))
            return SweepResult(str(d["name"]), grid, d["values"], float(d["wall"]),
                               str(d["backend"]), float(d["duration"]))
    except (OSError, KeyError, ValueError) as exc:
        raise ConfigError(f"sweep file {str(path)!r}: cannot read: {exc}") from None


def load_results(folder: str | Path, grid: Grid, duration: float) -> list[SweepResult]:
    """Every sweep saved in ``folder`` over this grid and scenario length, by name."""
    out = []
    for f in sorted(Path(folder).glob("sweep-*.npz")):
        r = load_result(f)
        if r.grid == grid and r.duration == duration:
            out.append(r)
    return out


def sweep(cfg: Config, grid: Grid, *, name: str = "", backend: str = "", jobs: int = 2,
          block: int = 125, stream: TextIO | None = None,
          executor: Executor | None = None) -> SweepResult:
    """Run ``cfg``'s controller over every plant of ``grid`` (``cfg.plant`` is the base) in
    blocks of ``block`` scenarios, on ``executor`` (default: ``jobs`` local processes); a
    progress bar on ``stream``."""
    from ecp210.rig.lab.progress import ProgressLine

    backend = backend or default_backend()
    if backend not in BACKENDS:
        raise ConfigError(f"sweep backend {backend!r}: allowed {', '.join(BACKENDS)}")
    if jobs < 1 or block < 1:
        raise ConfigError(f"sweep: jobs = {jobs}, block = {block}: must be >= 1")
    executor = executor if executor is not None else ProcessBlocks(jobs)
    blocks = split(cfg, grid, backend, block)
    bar = ProgressLine(sum(b.ticks for b in blocks), stream)
    text = f"{name} {grid.size} scenarios ({backend}, {executor.label})"
    w0 = time.perf_counter()
    results = executor.map(blocks, lambda done: bar.update(done, text))
    bar.update(bar.total, text, final=True)
    bar.close()
    values = gather(blocks, results, grid.size)
    return SweepResult(name, grid, values.reshape(*grid.shape, len(METRICS)),
                       time.perf_counter() - w0, backend, cfg.loop.duration)


def _worst(a: np.ndarray, keep: tuple[int, int]) -> np.ndarray:
    """Largest value over the axes not in ``keep`` (nan, i.e. never settled / fault, wins)."""
    other = tuple(i for i in range(a.ndim) if i not in keep)
    bad = np.isnan(a).any(axis=other)
    worst = np.nanmax(np.where(np.isnan(a), -np.inf, a), axis=other)
    return np.where(bad, np.nan, worst)


def plot_heatmaps(res: SweepResult, path: str | Path, dpi: int = 90) -> Path:
    """Worst-case steady error and settle time over k × (fc, w1, m2), one figure per variant;
    each cell also shows how many of its scenarios pass (settle ≤ 2 s, error ≤ 0.5 mm)."""
    from matplotlib import colormaps, colors
    from matplotlib.figure import Figure

    g = res.grid
    fig = Figure(figsize=(12, 6.5), layout="constrained")
    ax = fig.subplots(2, 3, squeeze=False)
    passed = res.passed()
    err = np.where(res.metric("faults") > 0, np.nan, res.metric("steady_error") * 1e3)
    settle = np.where(res.metric("faults") > 0, np.nan, res.metric("settle_time"))
    for col, other in enumerate(("fc", "w1", "m2")):
        j = AXES.index(other)
        cnt = passed.sum(axis=tuple(i for i in range(4) if i not in (0, j)))
        per = math.prod(s for i, s in enumerate(g.shape) if i not in (0, j))
        for row, (data, label, norm) in enumerate((
                (_worst(err, (0, j)), "worst steady error (mm)",
                 colors.LogNorm(vmin=1e-3, vmax=20.0)),
                (_worst(settle, (0, j)), "worst settle time (s)",
                 colors.Normalize(vmin=0.0, vmax=4.0)))):
            a = ax[row, col]
            cmap = colormaps["viridis"].with_extremes(bad="0.35", over="orangered")
            im = a.imshow(np.ma.masked_invalid(data).T, origin="lower", aspect="auto",
                          cmap=cmap, norm=norm)
            a.set_xticks(range(len(g.k)), [f"{v:.0f}" for v in g.k], fontsize=7)
            a.set_yticks(range(len(g.axis(other))), [f"{v:.3g}" for v in g.axis(other)],
                         fontsize=7)
            a.set_title(f"cell: passing of {per}", fontsize=8)
            a.set_xlabel(AXIS_DOC["k"])
            a.set_ylabel(AXIS_DOC[other])
            shade = np.ma.filled(norm(np.ma.masked_invalid(data)), 0.0)
            for xi in range(len(g.k)):
                for yi in range(len(g.axis(other))):
                    a.text(xi, yi, str(cnt[xi, yi]), ha="center", va="center", fontsize=6,
                           color="k" if shade[xi, yi] > 0.6 else "w")
            fig.colorbar(im, ax=a, label=label, shrink=0.9, extend="max")
    fig.suptitle(f"{res.name}: worst case over the other two axes (grey: never settled or "
                 f"fault; red: beyond the scale); cell text: scenarios passing (settle ≤ "
                 f"{SETTLE_LIMIT:g} s, error ≤ 0.5 mm)", fontsize=10)
    fig.savefig(path, dpi=dpi)
    return Path(path)


def summary_rows(results: Sequence[SweepResult]) -> list[dict[str, Any]]:
    """Per variant: pass counts over the whole grid and over the k axis at nominal fc, w1, m2;
    steady errors of the runs without a fault, settle times of those that settled."""
    rows = []
    for r in results:
        p = r.passed()
        g = r.grid
        nominal = tuple(g.axis(a).index(v) if v in g.axis(a) else None
                        for a, v in (("fc", 1.0), ("w1", 0.0), ("m2", 1.0)))
        kline = (f"{int(p[(slice(None), *nominal)].sum())}/{len(g.k)}"
                 if None not in nominal else "—")
        faulted = r.metric("faults") > 0
        err = r.metric("steady_error")[~faulted] * 1e3
        st = r.metric("settle_time")
        fin = st[np.isfinite(st)]
        rows.append({
            "variant": r.name, "scenarios": g.size, "pass": f"{int(p.sum())}/{g.size}",
            "k line": kline, "faults": int(faulted.sum()),
            "never settled": int(np.isnan(st).sum()),
            "median err (mm)": float(np.median(err)) if len(err) else math.nan,
            "worst err (mm)": float(np.max(err)) if len(err) else math.nan,
            "median settle (s)": float(np.median(fin)) if len(fin) else math.nan,
            "worst settle (s)": float(np.max(fin)) if len(fin) else math.nan,
            "wall (s)": r.wall, "backend": r.backend})
    return rows


def summary_table(results: Sequence[SweepResult]) -> str:
    """:func:`summary_rows` as markdown."""
    from ecp210.rig.lab.report import markdown_table

    rows = summary_rows(results)
    cols = tuple((k, k) for k in rows[0]) if rows else ()
    return markdown_table(rows, cols)
