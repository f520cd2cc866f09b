"""Robustness map: SIL over a grid of plants, the model fixed (``ecp210 experiment sweep``).

Grid axes (the controller's ``[model]`` stays that of its configuration): any of
:data:`ALL_AXES` (``[sweep]`` section, ``--axis``); all are the plant's (``[plant]``, e.g.
``delay`` the actuation delay) but ``x2d``, the setpoint of the scenario's ``[controller]``
(validated as its configuration, metrics against it). The default grid is the spring
``k`` ∈ [105, 375] N/m, a common factor ``fc`` ∈ [0.5, 2] on Fc1 and Fc2 (log-spaced), the
amplitude ``w1`` ∈ [0, 0.3] N of the sine perturbation (48) (ω = 1 rad/s) and a factor ``m2``
∈ [0.8, 1.2] on the cart-2 mass. Scenario ``i`` is the C-order index over the axes.

Back ends:

- ``kernel`` (default for the laws written as kernels, ``Law.kernel``): a block
  of scenarios runs in the compiled loop of :mod:`ecp210.rig.lab.kernel`, the very kernels
  of a single run's tick (controller, safety filter, sensors, actuator, plant step), parallel
  over scenarios on ``jobs`` threads, in this process;
- ``runs``: one :func:`ecp210.rig.lab.experiment.run_sil` per scenario (the single-run path;
  the only one for PI, PD, state feedback and ``python:`` controllers), blocks in ``jobs``
  worker processes.

The scenarios go out in :class:`Block` s, each a pure function of (configuration, block of
scenarios) -> metrics (:func:`run_block`, the unit of work of a sweep, a tuner and a cluster's
worker), to an :class:`Executor`: this process (:class:`KernelBlocks`, the default of the
``kernel`` back end), ``jobs`` local worker processes (:class:`ProcessBlocks`, the default of
``runs``) or a Dask cluster (:mod:`ecp210.rig.lab.cluster`); the results are gathered by
scenario index (:func:`gather`). A progress bar counts scenario-ticks.
"""

from __future__ import annotations

import functools
import itertools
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
from ecp210.rig.lab.kernel import METRICS, compiled, evaluate, refusal
from ecp210.sim.settings import Perturbation, PlantSettings

AXES = ("k", "fc", "w1", "m2")
"""The axes of the default grid."""
ALL_AXES = ("k", "fc", "fc1", "fc2", "w1", "w1_omega", "m1", "m2", "noise", "delay", "x2d")
"""Every axis a grid may have (``[sweep]`` keys), in their C order."""
AXIS_DOC = {"k": "plant spring k (N/m)", "fc": "Fc1, Fc2 factor", "fc1": "Fc1 factor",
            "fc2": "Fc2 factor", "m1": "m1 factor", "m2": "m2 factor",
            "w1": "w1 amplitude (N)", "w1_omega": "w1 frequency (rad/s)",
            "noise": "encoder noise (m)", "delay": "actuation delay (s)",
            "x2d": "setpoint x2d (m)"}
LOG_AXES = ("fc", "fc1", "fc2")
"""Axes whose points are log-spaced (the others: linear)."""
NOMINAL = {"fc": 1.0, "fc1": 1.0, "fc2": 1.0, "m1": 1.0, "m2": 1.0, "w1": 0.0, "delay": 0.0}
"""The value of an axis given one point (the others: its lower bound)."""
DEFAULT_N = (10, 5, 4, 5)
"""Points per axis: 1000 scenarios; every axis but k contains its nominal value."""
SETTLE_LIMIT = 2.0
"""A scenario passes when x2 stays within ±0.5 mm of x2d from at most this time on (s)."""


def axis_points(name: str, lo: float, hi: float, n: int) -> tuple[float, ...]:
    """The ``n`` points of an axis over ``[lo, hi]`` (one point: its nominal value)."""
    if n == 1:
        return (NOMINAL.get(name, lo),)
    space = np.geomspace if name in LOG_AXES else np.linspace
    return tuple(float(x) for x in space(lo, hi, n))


class Grid:
    """The scenario grid: named axes (:data:`ALL_AXES`) and their points; scenario ``i`` is
    the C-order index over the axes in the order given."""

    def __init__(self, **axes: Sequence[float]) -> None:
        bad = [a for a in axes if a not in ALL_AXES]
        if bad or not axes or any(len(v) == 0 for v in axes.values()):
            raise ConfigError(f"sweep grid {sorted(axes)}: give points on one or more of "
                              f"{', '.join(ALL_AXES)}")
        self.axes = tuple((a, tuple(float(x) for x in v)) for a, v in axes.items())

    def __getattr__(self, name: str) -> tuple[float, ...]:
        for a, v in self.__dict__.get("axes", ()):
            if a == name:
                return v
        raise AttributeError(name)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Grid) and other.axes == self.axes

    def __hash__(self) -> int:
        return hash(self.axes)

    def __repr__(self) -> str:
        return f"Grid({', '.join(f'{a}={v}' for a, v in self.axes)})"

    @classmethod
    def make(cls, n: Sequence[int] = DEFAULT_N, *, k: tuple[float, float] = (105.0, 375.0),
             fc: tuple[float, float] = (0.5, 2.0), w1: tuple[float, float] = (0.0, 0.3),
             m2: tuple[float, float] = (0.8, 1.2)) -> Grid:
        """``n`` points per axis (k, fc, w1, m2); one point gives the nominal value
        (the lower k bound for k)."""
        if len(n) != 4 or any(int(v) != v or v < 1 for v in n):
            raise ConfigError(f"sweep --n {list(n)}: give 4 positive integers (points of "
                              f"{', '.join(AXES)})")
        ranges = {"k": k, "fc": fc, "w1": w1, "m2": m2}
        return cls(**{a: axis_points(a, *ranges[a], int(m)) for a, m in zip(AXES, n,
                                                                            strict=True)})

    @classmethod
    def from_settings(cls, s: Any) -> Grid:
        """The grid of a ``[sweep]`` section (:class:`~ecp210.rig.settings.SweepSettings`)."""
        return cls(**{a: axis_points(a, spec[0], spec[1], int(spec[2])) for a in ALL_AXES
                      if (spec := getattr(s, a))})

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(a for a, _ in self.axes)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for _, v in self.axes)

    @property
    def size(self) -> int:
        return math.prod(self.shape)

    def axis(self, name: str) -> tuple[float, ...]:
        return getattr(self, name)

    def points(self) -> list[tuple[float, ...]]:
        """The axis values of every scenario, C order."""
        return list(itertools.product(*(v for _, v in self.axes)))

    def plants(self, base: PlantSettings) -> list[PlantSettings]:
        """The plant of every scenario, from ``base`` (its other keys kept)."""
        return [apply_axes(base, dict(zip(self.names, p, strict=True))) for p in self.points()]

    def setpoints(self, cfg: Config) -> tuple[float, ...]:
        """The setpoint x2d (m) of every scenario when the grid sweeps ``x2d`` (``()``: it
        does not, each runs ``cfg``'s), each checked as ``cfg`` with it would be (one line
        naming the axis otherwise)."""
        if "x2d" not in self.names:
            return ()
        if cfg.reference.profile.strip():
            raise ConfigError("sweep axis x2d: the [reference] profile sets the setpoint; drop "
                              "the axis or the profile")
        for x in self.x2d:
            try:
                cfg.with_overrides(controller={"x2d": x})
            except ConfigError as exc:
                why = str(exc).removeprefix("override: ")
                raise ConfigError(f"sweep axis x2d: {why}") from None
        at = self.names.index("x2d")
        return tuple(p[at] for p in self.points())


def apply_axes(base: PlantSettings, values: dict[str, float]) -> PlantSettings:
    """``base`` at one grid point: ``k`` the spring, ``fc`` / ``fc1`` / ``fc2`` / ``m1`` /
    ``m2`` factors, ``w1`` the amplitude of w1 = ``w1`` sin(ω t) N (ω = ``w1_omega``, 1 rad/s
    by default; 0 N: no perturbation), ``noise`` the encoder noise (m), ``delay`` the
    actuation delay (s). ``x2d`` is the controller's (:meth:`Grid.setpoints`): no change."""
    v = values.get
    change: dict[str, Any] = {
        "k": float(v("k", base.k)),
        "fc1": base.fc1 * v("fc", 1.0) * v("fc1", 1.0) if ("fc" in values or "fc1" in values)
        else base.fc1,
        "fc2": base.fc2 * v("fc", 1.0) * v("fc2", 1.0) if ("fc" in values or "fc2" in values)
        else base.fc2,
        "m1": base.m1 * v("m1", 1.0), "m2": base.m2 * v("m2", 1.0)}
    if "w1" in values or "w1_omega" in values:
        amp = v("w1", base.w1.amplitude if base.w1.kind == "sine" else 0.0)
        om = v("w1_omega", 1.0 if "w1" in values else base.w1.omega)
        change["w1"] = Perturbation(kind="sine", amplitude=amp, omega=om) if amp else Perturbation()
    if "noise" in values:
        change["encoder"] = base.encoder.replace(noise=float(values["noise"]))
    if "delay" in values:
        change["delay"] = float(values["delay"])
    return base.replace(**change)


def scenario_plant(base: PlantSettings, k: float, fc: float, w1: float, m2: float
                   ) -> PlantSettings:
    """``base`` with spring ``k``, Fc1/Fc2 × ``fc``, w1 = ``w1`` sin(t) N, m2 × ``m2``."""
    return apply_axes(base, {"k": k, "fc": fc, "w1": w1, "m2": m2})


def run_single(cfg: Config, plants: Sequence[PlantSettings], progress: Any = None,
               x2d: Sequence[float] | None = None) -> np.ndarray:
    """Metrics (rows: scenarios, columns: :data:`METRICS`) of ``cfg``'s controller on each plant,
    one :func:`~ecp210.rig.lab.experiment.run_sil` per plant (the per-run path); with ``x2d``,
    scenario ``i``'s configuration has ``[controller] x2d = x2d[i]``."""
    from ecp210.rig.lab.experiment import run_sil

    out = np.empty((len(plants), len(METRICS)))
    for i, p in enumerate(plants):
        goal = {} if x2d is None else {"controller": {"x2d": float(x2d[i])}}
        m = run_sil(cfg.with_overrides(plant=p.to_dict(), **goal)).metrics()
        out[i] = [getattr(m, f) for f in METRICS]
        if progress is not None:
            progress(round(cfg.loop.duration / cfg.loop.period))
    return out


BACKENDS = {"kernel": evaluate, "runs": run_single}
"""How a block's metrics are computed (:func:`run_block`)."""


@dataclass(frozen=True)
class Block:
    """Scenarios ``first``, ``first + 1``, ... of a grid (their plants) for one configuration
    and back end: the unit of work an executor ships (:func:`run_block` of it is a pure
    function of the block)."""

    backend: str
    cfg: Config
    first: int
    plants: tuple[PlantSettings, ...]
    x2d: tuple[float, ...] = ()
    """The scenarios' setpoints (m) when the grid sweeps them (``()``: ``cfg``'s)."""

    @property
    def ticks(self) -> int:
        """Scenario-ticks of the block (what the progress bar counts)."""
        return len(self.plants) * max(1, round(self.cfg.loop.duration / self.cfg.loop.period))


def run_block(block: Block, progress: Any = None) -> np.ndarray:
    """Metrics of the block's scenarios (rows, in order; columns :data:`METRICS`)."""
    return BACKENDS[block.backend](block.cfg, list(block.plants), progress,
                                   list(block.x2d) if block.x2d else None)


@functools.lru_cache(maxsize=8)
def grid_plants(grid: Grid, base: PlantSettings) -> tuple[PlantSettings, ...]:
    """:meth:`Grid.plants` of ``base``, kept: a tuner splits the same grid for every candidate
    of every round (building the 1000 plants was a quarter of a raced candidate)."""
    return tuple(grid.plants(base))


def split(cfg: Config, grid: Grid, backend: str, size: int,
          scenarios: Sequence[int] | None = None) -> list[Block]:
    """``grid``'s scenarios (plants from ``cfg.plant``) in blocks of ``size`` for ``backend``
    (``""``: :func:`default_backend`; one ``cfg`` cannot run on: ConfigError); with
    ``scenarios``, only those (indices, in that order; a block's ``first`` then counts
    positions in it)."""
    backend = check_backend(cfg, backend)
    if size < 1:
        raise ConfigError(f"sweep: block = {size}: must be >= 1")
    plants, x2d = grid_plants(grid, cfg.plant), grid.setpoints(cfg)
    if scenarios is not None:
        plants = [plants[i] for i in scenarios]
        x2d = tuple(x2d[i] for i in scenarios) if x2d else ()
    return [Block(backend, cfg, i, tuple(plants[i:i + size]), x2d[i:i + size])
            for i in range(0, len(plants), size)]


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


class KernelBlocks:
    """Blocks one after the other in this process, each parallel over its scenarios on
    ``jobs`` threads (the compiled loop's ``prange``): the ``kernel`` back end's executor on
    one machine."""

    def __init__(self, jobs: int = 2) -> None:
        if jobs < 1:
            raise ConfigError(f"sweep: jobs = {jobs}: must be >= 1")
        self.jobs = jobs
        self.label = f"{jobs} threads"

    def __enter__(self) -> KernelBlocks:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def map(self, blocks: Sequence[Block], poll: Callable[[int], None]) -> list[np.ndarray]:
        import numba

        numba.set_num_threads(min(self.jobs, numba.config.NUMBA_NUM_THREADS))
        done = 0

        def count(n: int) -> None:
            nonlocal done
            done += n
            poll(done)

        return [run_block(b, count) for b in blocks]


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


def default_backend(cfg: Config) -> str:
    """``kernel`` when ``cfg`` runs in the compiled loop (a law with a kernel, a constant
    setpoint), else ``runs``."""
    return "kernel" if compiled(cfg) else "runs"


def check_backend(cfg: Config, backend: str) -> str:
    """``backend`` (``""``: :func:`default_backend`) if ``cfg`` can run on it; ConfigError
    with one line otherwise."""
    backend = backend or default_backend(cfg)
    if backend not in BACKENDS:
        raise ConfigError(f"sweep backend {backend!r}: allowed {', '.join(BACKENDS)}")
    if backend == "kernel" and (why := refusal(cfg)):
        raise ConfigError(f"sweep backend 'kernel': {why}; use --backend runs")
    return backend


def local_executor(backend: str, jobs: int) -> KernelBlocks | ProcessBlocks:
    """This machine's executor of ``backend``: :class:`KernelBlocks` for ``kernel``,
    :class:`ProcessBlocks` for ``runs``."""
    return KernelBlocks(jobs) if backend == "kernel" else ProcessBlocks(jobs)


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
                            duration=self.duration, axes=np.array(self.grid.names),
                            **{f"axis_{a}": np.array(v) for a, v in self.grid.axes})
        return path


def load_result(path: str | Path) -> SweepResult:
    """A :meth:`SweepResult.save` file read back; other layouts raise ConfigError."""
    try:
        with np.load(path) as d:
            if tuple(str(m) for m in d["metrics"]) != METRICS:
                raise ConfigError(f"sweep file {str(path)!r}: metrics {list(d['metrics'])} "
                                  f"are not {list(METRICS)}")
            if "axes" in d:
                grid = Grid(**{str(a): d[f"axis_{a}"] for a in d["axes"]})
            else:  # saved before grids had other axes: the default four, by name
                grid = Grid(**{a: d[a] for a in AXES})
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
    blocks of ``block`` scenarios, on ``executor`` (default: :func:`local_executor` of the
    back end with ``jobs``); a progress bar on ``stream``."""
    from ecp210.rig.lab.progress import ProgressLine

    backend = check_backend(cfg, backend)
    if jobs < 1 or block < 1:
        raise ConfigError(f"sweep: jobs = {jobs}, block = {block}: must be >= 1")
    executor = executor if executor is not None else local_executor(backend, jobs)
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
    """Worst-case steady error and settle time over the first axis × each other axis (k ×
    (fc, w1, m2) on the default grid), one figure per variant; each cell also shows how many
    of its scenarios pass (settle ≤ 2 s, error ≤ 0.5 mm). Errors below the scale's 1 µm (0
    on an x2d = 0 setpoint, where cart 2 never moves) take its lowest colour."""
    from matplotlib import colormaps, colors
    from matplotlib.figure import Figure

    g = res.grid
    x = g.names[0]
    others = g.names[1:] or (None,)
    fig = Figure(figsize=(4 * len(others) + 0.5, 6.5), layout="constrained")
    ax = fig.subplots(2, len(others), squeeze=False)
    passed = res.passed()
    err = np.where(res.metric("faults") > 0, np.nan, res.metric("steady_error") * 1e3)
    settle = np.where(res.metric("faults") > 0, np.nan, res.metric("settle_time"))
    nd = len(g.shape)
    for col, other in enumerate(others):
        keep = (0,) if other is None else (0, g.names.index(other))
        ys = (0.0,) if other is None else g.axis(other)
        cnt = passed.sum(axis=tuple(i for i in range(nd) if i not in keep)).reshape(
            len(g.axis(x)), len(ys))
        per = math.prod(s for i, s in enumerate(g.shape) if i not in keep)
        for row, (data, label, norm) in enumerate((
                (np.clip(_worst(err, keep), 1e-3, None), "worst steady error (mm)",
                 colors.LogNorm(vmin=1e-3, vmax=20.0)),
                (_worst(settle, keep), "worst settle time (s)",
                 colors.Normalize(vmin=0.0, vmax=4.0)))):
            data = data.reshape(len(g.axis(x)), len(ys))
            a = ax[row, col]
            cmap = colormaps["viridis"].with_extremes(bad="0.35", over="orangered")
            im = a.imshow(np.ma.masked_invalid(data).T, origin="lower", aspect="auto",
                          cmap=cmap, norm=norm)
            a.set_xticks(range(len(g.axis(x))), [f"{v:.3g}" for v in g.axis(x)], fontsize=7)
            a.set_yticks(range(len(ys)), [f"{v:.3g}" for v in ys] if other else [""],
                         fontsize=7)
            a.set_title(f"cell: passing of {per}", fontsize=8)
            a.set_xlabel(AXIS_DOC[x])
            a.set_ylabel(AXIS_DOC[other] if other else "")
            shade = np.ma.filled(norm(np.ma.masked_invalid(data)), 0.0)
            for xi in range(len(g.axis(x))):
                for yi in range(len(ys)):
                    a.text(xi, yi, str(cnt[xi, yi]), ha="center", va="center", fontsize=6,
                           color="k" if shade[xi, yi] > 0.6 else "w")
            fig.colorbar(im, ax=a, label=label, shrink=0.9, extend="max")
    fig.suptitle(f"{res.name}: worst case over the other axes (grey: never settled or "
                 f"fault; red: beyond the scale); cell text: scenarios passing (settle ≤ "
                 f"{SETTLE_LIMIT:g} s, error ≤ 0.5 mm)", fontsize=10)
    fig.savefig(path, dpi=dpi)
    return Path(path)


def summary_rows(results: Sequence[SweepResult]) -> list[dict[str, Any]]:
    """Per variant: pass counts over the whole grid and over the first axis (k on the default
    grid) at the nominal values of the others (:data:`NOMINAL`); steady errors of the runs
    without a fault, settle times of those that settled."""
    rows = []
    for r in results:
        p = r.passed()
        g = r.grid
        first = g.names[0]
        nominal = tuple(g.axis(a).index(NOMINAL[a]) if NOMINAL.get(a) in g.axis(a) else None
                        for a in g.names[1:])
        kline = (f"{int(p[(slice(None), *nominal)].sum())}/{len(g.axis(first))}"
                 if None not in nominal else "—")
        faulted = r.metric("faults") > 0
        err = r.metric("steady_error")[~faulted] * 1e3
        st = r.metric("settle_time")
        fin = st[np.isfinite(st)]
        rows.append({
            "variant": r.name, "scenarios": g.size, "pass": f"{int(p.sum())}/{g.size}",
            f"{first} line": kline, "faults": int(faulted.sum()),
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
