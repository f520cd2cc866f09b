"""System identification of model (1)-(5) from logged positions, force and time alone.

Each cart's equation of (1), with the dead-zone spring (2)/(3) and friction (4),

    ``(m1 + Δm1) ẍ1 + σ01 ẋ1 + Fc1 sgn ẋ1 + k dz(x1 − x2 − e; c) = g u``
    ``(m2 + Δm2) ẍ2 + σ02 ẋ2 + Fc2 sgn ẋ2 − k dz(x1 − x2 − e; c) = 0``

(``g`` the force scale, applied force per commanded N; ``Δm`` a known added mass, the ECP
manual's brass weights; ``e`` the encoders' zero relative to the centre of the gap) is linear
in ``θ = (m1, σ01, Fc1, k, m2, σ02, Fc2[, g])`` for a given gap ``c`` and offset ``e``.

Derivatives without differentiating noise (the modulating-function / state-variable-filter
method): both sides are filtered by a smooth kernel ``w`` (``w(τ) = 8/(3T) sin⁴(πτ/T)`` on
``[0, T]``, unit area, ``w`` and its first three derivatives 0 at both ends, so the
trapezoid sums below are accurate to high order), and integration by parts moves the
derivatives onto the kernel, ``w * ẍ = w'' * x`` and ``w * ẋ = w' * x``, so the filtered
equations hold exactly (to the quadrature) with the positions themselves; the held command
(tick k's force acts over ``[t_k, t_{k+1}]``) is integrated interval by interval. Coulomb
friction is set-valued at ``ẋ = 0`` (sticking), so a row is used only when its cart slides
throughout the kernel window (``|ẋ̂| >= v_stick``, ẋ̂ a Savitzky–Golay estimate that also
gives the sign). ``c`` and ``e`` are found by minimising the projected residual (variable
projection: a grid, then Nelder–Mead); the equations are weighted by their residual RMS
(two passes). Confidence intervals: a moving-block bootstrap over rows (blocks much longer
than the kernel, so the filter's correlation stays inside a block), ``c`` re-estimated on a
grid in every replicate, ``e`` held.

Identifiability: positions and the command fix every parameter up to the common factor
``g`` (multiply both equations by any number), so ``g`` must be given (the driver's
calibration, ``docs/hardware.md`` §4: ``scale = 1``) or fixed by a log with a known added
mass (then ``g`` is estimated). ``σ`` and ``Fc`` separate only when the sliding speed varies
within each direction; ``c`` and ``e`` only when the spring engages and releases; ``k`` and
the masses only with the spring engaged part of the time. The designed excitation of
:mod:`ecp210.rig.lab.excitation` does all three.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.interpolate
import scipy.optimize
import scipy.signal

from ecp210.control.model import Mechanics, dead_zone
from ecp210.errors import ConfigError
from ecp210.rig.telemetry.reader import Log

NAMES = ("m1", "sigma01", "fc1", "k", "m2", "sigma02", "fc2")
"""The linear parameters, in the order of θ (the scale ``g`` follows when estimated)."""
UNITS = {"m1": "kg", "sigma01": "kg/s", "fc1": "N", "k": "N/m", "m2": "kg", "sigma02": "kg/s",
         "fc2": "N", "scale": "", "c": "m", "offset": "m"}
SIGNALS = ("t", "x1", "x2", "u")
"""The logged signals the fit reads: tick time (s), positions (m), force written (N)."""
SG_WINDOW = 21
"""Savitzky–Golay window (samples, quadratic) of the velocity used for the sign and stick test."""
BLOCK = 0.5
"""Length of a bootstrap block (s)."""
BRIDGE = 10
"""Longest run of missed ticks bridged inside a stretch (a real-time run on a busy host misses
a few ticks at a time; splitting there would lose a kernel window at every gap)."""


@dataclass(frozen=True)
class Record:
    """One experiment: tick times (s), positions (m) and the force written (N), with the masses
    added to the carts for it (kg, known)."""

    t: np.ndarray
    x1: np.ndarray
    x2: np.ndarray
    u: np.ndarray
    dm1: float = 0.0
    dm2: float = 0.0
    name: str = ""


def record_from_log(log: Log, dm1: float = 0.0, dm2: float = 0.0) -> Record:
    """The signals of an ecp210 log as a :class:`Record`; a log without them, or too short, is
    a one-line :class:`ConfigError`."""
    missing = [s for s in SIGNALS if s not in log.ticks]
    if missing:
        raise ConfigError(f"log {str(log.path)!r}: has no {', '.join(missing)} signal; "
                          f"identification needs the tick fields {', '.join(SIGNALS)}")
    t, x1, x2, u = (np.asarray(log.ticks[s], float) for s in SIGNALS)
    if len(t) < 100:
        raise ConfigError(f"log {str(log.path)!r}: {len(t)} ticks; identification needs at "
                          "least 100 (a few seconds of excitation)")
    for name, arr in zip(SIGNALS, (t, x1, x2, u), strict=True):
        if not np.all(np.isfinite(arr)):
            raise ConfigError(f"log {str(log.path)!r}: signal {name} has non-finite values")
    return Record(t, x1, x2, u, dm1, dm2, str(log.path))


@dataclass(frozen=True)
class Kernel:
    """The modulating kernel of the module docstring on ``M + 1`` samples of ``dt``."""

    dt: float
    w: np.ndarray
    """Trapezoid-weighted samples of w, w', w'' (rows), for positions."""
    hold: np.ndarray
    """∫ w over each of the M hold intervals, for the held command."""

    @classmethod
    def of(cls, window: float, dt: float) -> Kernel:
        m = max(8, round(window / dt))
        span = m * dt
        tau = np.arange(m + 1) * dt
        om = math.pi / span
        amp = 8.0 / (3.0 * span)
        sn, cs = np.sin(om * tau), np.cos(om * tau)
        w = np.vstack([amp * sn ** 4, 4 * amp * om * sn ** 3 * cs,
                       4 * amp * om * om * sn * sn * (3 * cs * cs - sn * sn)])
        trap = np.full(m + 1, dt)
        trap[[0, -1]] = 0.5 * dt

        def area(z: np.ndarray) -> np.ndarray:  # ∫ amp sin⁴(om τ) dτ up to z = om τ
            return amp * (3 * z / 8 - np.sin(2 * z) / 4 + np.sin(4 * z) / 32) / om

        return cls(dt, w * trap, np.diff(area(om * tau)))

    @property
    def m(self) -> int:
        return self.w.shape[1] - 1

    def apply(self, x: np.ndarray, order: int) -> np.ndarray:
        """``w^(order) * x`` at the samples ``M..N-1`` (order 0 filters, 1 and 2 differentiate)."""
        return np.convolve(x, self.w[order], "valid")

    def held(self, u: np.ndarray) -> np.ndarray:
        """``w * u`` for the zero-order-held ``u`` (``u[j]`` over ``[t_j, t_j+1]``), same samples
        as :meth:`apply`."""
        return np.convolve(u[:-1], self.hold, "valid")


@dataclass
class Segment:
    """The filtered signals of one evenly sampled stretch of a record, at the rows kept."""

    a1: np.ndarray
    v1: np.ndarray
    s1: np.ndarray
    a2: np.ndarray
    v2: np.ndarray
    s2: np.ndarray
    u: np.ndarray
    ok1: np.ndarray
    ok2: np.ndarray
    t: np.ndarray
    dm1: float
    dm2: float
    dx: np.ndarray
    """x1 − x2 at every raw sample (the dead zone is applied, then filtered, per (c, e))."""
    kernel: Kernel

    def dz(self, c: float, e: float) -> np.ndarray:
        return self.kernel.apply(dead_zone(self.dx - e, c), 0)


def _stretches(rec: Record) -> tuple[float, list[tuple[np.ndarray, ...]]]:
    """The median period and the evenly sampled stretches ``(t, x1, x2, u)`` of ``rec``.

    Runs of up to :data:`BRIDGE` missed ticks are bridged (the box holds the last command, so
    ``u`` is held over the gap; the positions are a cubic spline through the samples, exact at
    every sample); longer gaps and uneven steps split the record.
    """
    d = np.diff(rec.t)
    dt = float(np.median(d))
    if not (math.isfinite(dt) and dt > 0.0):
        raise ConfigError(f"{rec.name or 'record'}: tick times do not increase")
    steps = np.rint(d / dt)
    bad = (steps < 1) | (steps > BRIDGE + 1) | (np.abs(d - steps * dt) > 0.01 * dt)
    edges = [0, *(np.flatnonzero(bad) + 1).tolist(), len(rec.t)]
    out = []
    for a, b in itertools.pairwise(edges):
        k = np.concatenate([[0], np.cumsum(steps[a:b - 1])]).astype(int)
        if b - a < 2 or k[-1] == b - a - 1:  # nothing missed: the samples as they are
            out.append((rec.t[a:b], rec.x1[a:b], rec.x2[a:b], rec.u[a:b]))
            continue
        grid = np.arange(k[-1] + 1)
        x1, x2 = (scipy.interpolate.CubicSpline(k, x[a:b])(grid) for x in (rec.x1, rec.x2))
        u = rec.u[a:b][np.searchsorted(k, grid, side="right") - 1]
        out.append((rec.t[a] + grid * dt, x1, x2, u))
    return dt, out


def segments(rec: Record, window: float, v_stick: float) -> list[Segment]:
    """Filter every evenly sampled stretch of ``rec`` long enough for the kernel."""
    dt, parts = _stretches(rec)
    ker = Kernel.of(window, dt)
    out = []
    for t, x1, x2, u in parts:
        if len(t) < max(3 * ker.m, SG_WINDOW + 1):
            continue
        v1 = scipy.signal.savgol_filter(x1, SG_WINDOW, 2, deriv=1, delta=dt)
        v2 = scipy.signal.savgol_filter(x2, SG_WINDOW, 2, deriv=1, delta=dt)
        box = np.ones(ker.m + 1)
        ok1 = np.convolve(np.abs(v1) < v_stick, box, "valid") == 0
        ok2 = np.convolve(np.abs(v2) < v_stick, box, "valid") == 0
        out.append(Segment(ker.apply(x1, 2), ker.apply(x1, 1), ker.apply(np.sign(v1), 0),
                           ker.apply(x2, 2), ker.apply(x2, 1), ker.apply(np.sign(v2), 0),
                           ker.held(u), ok1, ok2, t[ker.m:], rec.dm1, rec.dm2, x1 - x2, ker))
    return out


class Problem:
    """The stacked regression of every segment: rows ``A θ ≈ b`` of both equations; only the
    spring column depends on ``(c, e)``."""

    def __init__(self, segs: list[Segment], scale: float | None) -> None:
        self.segs = segs
        self.scale = scale
        """The force scale if given, None to estimate it."""
        p = len(NAMES) + (scale is None)
        blocks_a, blocks_b, eqs, ts = [], [], [], []
        for s in segs:
            a = np.zeros((len(s.a1), p))
            a[:, 0], a[:, 1], a[:, 2] = s.a1, s.v1, s.s1
            b = -s.dm1 * s.a1
            if scale is None:
                a[:, 7] = -s.u
            else:
                b = b + scale * s.u
            blocks_a.append(a[s.ok1])
            blocks_b.append(b[s.ok1])
            eqs.append(np.ones(int(s.ok1.sum())))
            ts.append(s.t[s.ok1])
            a = np.zeros((len(s.a2), p))
            a[:, 4], a[:, 5], a[:, 6] = s.a2, s.v2, s.s2
            blocks_a.append(a[s.ok2])
            blocks_b.append(-s.dm2 * s.a2[s.ok2])
            eqs.append(np.full(int(s.ok2.sum()), 2.0))
            ts.append(s.t[s.ok2])
        self.a = np.vstack(blocks_a)
        self.b = np.concatenate(blocks_b)
        self.eq = np.concatenate(eqs)
        """Equation (1 or 2) of every row."""
        self.t = np.concatenate(ts)
        """Time of every row (s)."""

    def design(self, c: float, e: float) -> np.ndarray:
        """``A`` with the spring column ``±w * dz(x1 − x2 − e; c)`` of ``(c, e)``."""
        cols = []
        for s in self.segs:
            dz = s.dz(c, e)
            cols += [dz[s.ok1], -dz[s.ok2]]
        a = self.a.copy()
        a[:, 3] = np.concatenate(cols)
        return a


def _solve(a: np.ndarray, b: np.ndarray, wt: np.ndarray) -> tuple[np.ndarray, float]:
    """Weighted least squares by the column-scaled normal equations; ``(θ, cost)``."""
    aw, bw = a * wt[:, None], b * wt
    norm = np.sqrt(np.einsum("ij,ij->j", aw, aw))
    norm[norm == 0.0] = 1.0  # a spring never engaged at this c: its column is 0
    an = aw / norm
    theta = np.linalg.lstsq(an.T @ an, an.T @ bw, rcond=None)[0] / norm
    r = aw @ theta - bw
    return theta, float(r @ r)


class _Projected:
    """The least-squares cost as a function of ``(c, e)`` alone (variable projection), with the
    normal equations of the columns that do not depend on them computed once."""

    def __init__(self, prob: Problem, weights: np.ndarray) -> None:
        self.prob, self.w = prob, weights
        self.aw = prob.a * weights[:, None]
        self.bw = prob.b * weights
        self.gram = self.aw.T @ self.aw
        self.h = self.aw.T @ self.bw
        self.bb = float(self.bw @ self.bw)

    def cost(self, c: float, e: float) -> float:
        d = self.prob.design(c, e)[:, 3] * self.w
        g, h = self.gram.copy(), self.h.copy()
        col = self.aw.T @ d
        col[3] = d @ d
        g[:, 3], g[3, :] = col, col
        h[3] = d @ self.bw
        norm = np.sqrt(np.diag(g))
        norm[norm == 0.0] = 1.0
        th = np.linalg.lstsq(g / np.outer(norm, norm), h / norm, rcond=None)[0]
        return max(0.0, self.bb - float(h / norm @ th))

    def minimise(self, c: float, e: float) -> tuple[float, float]:
        """``(c, e)`` of least cost, by Nelder–Mead from ``(c, e)``."""
        ref = self.cost(c, e) or 1.0
        res = scipy.optimize.minimize(lambda q: self.cost(abs(q[0]), q[1]) / ref, [c, e],
                                      method="Nelder-Mead",
                                      options={"xatol": 1e-7, "fatol": 1e-10})
        return abs(float(res.x[0])), float(res.x[1])


@dataclass(frozen=True)
class Estimate:
    """A value with its bootstrap confidence interval."""

    value: float
    lo: float
    hi: float


@dataclass(frozen=True)
class Fit:
    """The identified parameters and the fit's quality."""

    params: dict[str, Estimate]
    """m1, sigma01, fc1, k, m2, sigma02, fc2, scale, c, offset (``scale`` with lo = hi when
    given; ``offset`` held in the bootstrap)."""
    scale_given: bool
    rows: tuple[int, int]
    """Rows of equation 1 and 2 used (samples with the cart sliding over the whole window)."""
    rms: tuple[float, float]
    """Residual RMS of each equation (N)."""
    r2: tuple[float, float]
    """R² of each cart's inertial force m ẍ against the rest of its equation."""
    confidence: float
    replicates: int

    def mechanics(self) -> Mechanics:
        """The identified ``[model]`` (one-line ConfigError if a value is not physical)."""
        keys = {n: self.params[n].value for n in (*NAMES, "c")}
        bad = [f"{n} = {v:.4g}" for n, v in keys.items()
               if v < 0.0 or (n in ("m1", "m2") and v <= 0.0)]
        if bad:
            raise ConfigError(f"identification: {', '.join(bad)} is not physical; the "
                              "experiment did not excite it (longer or larger excitation)")
        return Mechanics(**keys)

    def lines(self) -> list[str]:
        """The result as a table: value, confidence interval and its half-width in %."""
        pct = round(100 * self.confidence)
        out = [f"{'parameter':<10} {'value':>11} {f'{pct}% interval':>25} {'±%':>7}"]
        for name, est in self.params.items():
            unit = UNITS[name]
            if name == "scale" and self.scale_given:
                out.append(f"{name:<10} {est.value:11.5g} {'(given)':>25}")
                continue
            if name == "offset":
                out.append(f"{name:<10} {est.value:11.5g} {'(held)':>25} {'':>7}  {unit}")
                continue
            half = 0.5 * (est.hi - est.lo)
            rel = f"{100 * half / abs(est.value):6.1f}" if est.value else "   inf"
            out.append(f"{name:<10} {est.value:11.5g} [{est.lo:11.5g}, {est.hi:11.5g}] "
                       f"{rel:>7}  {unit}")
        out.append(f"rows used: cart 1 {self.rows[0]}, cart 2 {self.rows[1]} (sliding throughout "
                   "the kernel window)")
        out.append(f"residual RMS: cart 1 {self.rms[0]:.4g} N, cart 2 {self.rms[1]:.4g} N;  "
                   f"R²: cart 1 {self.r2[0]:.6f}, cart 2 {self.r2[1]:.6f}")
        out.append(f"intervals: moving-block bootstrap, {self.replicates} replicates of "
                   f"{BLOCK:g} s blocks (c re-fitted, offset held)")
        return out


def fit(records: Sequence[Record], *, scale: float | None = 1.0, window: float = 0.1,
        v_stick: float = 2e-3, c_max: float = 0.03, bootstrap: int = 200,
        confidence: float = 0.95, seed: int = 0,
        progress: Callable[[int, int], None] | None = None) -> Fit:
    """Identify model (1)-(5) from ``records`` (the module docstring).

    Parameters
    ----------
    records : sequence of Record
        One or more experiments on the same rig (with known added masses each).
    scale : float or None
        The force scale ``g`` (applied N per commanded N); None estimates it, which needs a
        record with an added mass.
    window : float
        Kernel length ``T`` (s): longer averages encoder noise, shorter keeps more rows
        between the stops.
    v_stick : float
        Speed (m/s) below which a cart counts as stuck.
    c_max : float
        Largest backlash gap searched (m).
    bootstrap : int
        Bootstrap replicates for the intervals (0: none, intervals collapse on the value).
    progress : callable, optional
        Called with ``(done, total)`` as the bootstrap runs.

    Returns
    -------
    Fit
    """
    if not records:
        raise ConfigError("identification: no experiment given")
    if scale is None and not any(r.dm1 or r.dm2 for r in records):
        raise ConfigError("identification: the force scale is not identifiable from "
                          "positions and force alone; give it (scale, the driver's "
                          "calibration) or add a log with a known added mass")
    if scale is not None and not (math.isfinite(scale) and scale > 0.0):
        raise ConfigError(f"identification: scale = {scale!r}: must be > 0")
    segs = [s for r in records for s in segments(r, window, v_stick)]
    need = 2 * len(NAMES)
    n1 = sum(int(s.ok1.sum()) for s in segs)
    n2 = sum(int(s.ok2.sum()) for s in segs)
    if min(n1, n2) < 50 * need:
        names = ", ".join(r.name or "record" for r in records)
        raise ConfigError(f"{names}: only {n1} (cart 1) and {n2} (cart 2) samples with the "
                          f"cart sliding; identification needs {50 * need} of each (an "
                          "excitation that keeps both carts moving: ecp210 identify without "
                          "--from)")
    prob = Problem(segs, scale)

    b, eq = prob.b, prob.eq

    weights = np.ones(len(b))
    grid = np.linspace(0.0, c_max, 31)
    proj = _Projected(prob, weights)
    c, e = min(grid, key=lambda c: proj.cost(c, 0.0)), 0.0
    for _ in range(2):  # pass 1 unweighted, pass 2 each equation by its residual RMS
        c, e = _Projected(prob, weights).minimise(c, e)
        a = prob.design(c, e)
        theta, _ = _solve(a, b, weights)
        r = a @ theta - b
        rms_eq = [float(np.sqrt(np.mean(r[eq == i] ** 2))) or 1.0 for i in (1, 2)]
        weights = np.where(eq == 1, 1.0 / rms_eq[0], 1.0 / rms_eq[1])
    a = prob.design(c, e)
    theta, _ = _solve(a, b, weights)
    r = a @ theta - b
    rms = (float(np.sqrt(np.mean(r[eq == 1] ** 2))), float(np.sqrt(np.mean(r[eq == 2] ** 2))))
    inertial = [a[eq == i, col] * theta[col] for i, col in ((1, 0), (2, 4))]
    r2a, r2b = (1.0 - float(np.sum(r[eq == i] ** 2)) / float(np.sum((f - f.mean()) ** 2))
                for i, f in zip((1, 2), inertial, strict=True))
    boot = _bootstrap(prob, c, e, weights, bootstrap, seed, c_max, progress)
    q = (0.5 * (1 - confidence), 0.5 * (1 + confidence))
    values = [*theta.tolist()] + ([] if scale is None else [scale]) + [c]
    names = [*NAMES, "scale", "c"]
    params = {}
    for i, (name, v) in enumerate(zip(names, values, strict=True)):
        if (name == "scale" and scale is not None) or not len(boot):
            params[name] = Estimate(v, v, v)
        else:
            lo, hi = np.quantile(boot[:, i if name != "c" else -1], q)
            params[name] = Estimate(v, float(lo), float(hi))
    params["offset"] = Estimate(e, e, e)
    return Fit(params, scale is not None, (n1, n2), rms, (r2a, r2b), confidence, len(boot))


def _bootstrap(prob: Problem, c: float, e: float, weights: np.ndarray, n: int, seed: int,
               c_max: float, progress: Callable[[int, int], None] | None) -> np.ndarray:
    """Replicates of ``θ`` (and ``c``, last column) from resampled blocks of rows.

    The normal equations of every block are summed per replicate, for each ``c`` of a grid
    around the estimate; each replicate's ``c`` is the grid point of least cost refined by a
    parabola through its neighbours, shifted by what that grid estimate gives on the data
    itself (so the grid's own bias cancels)."""
    if n <= 0:
        return np.zeros((0, 0))
    span = max(2e-3, 0.2 * c)
    grid = np.unique(np.clip(np.linspace(c - span, c + span, 41), 0.0, c_max))
    block = np.floor((prob.t - prob.t.min()) / BLOCK).astype(int) * 2 + (prob.eq == 2)
    order = np.argsort(block, kind="stable")
    starts = np.flatnonzero(np.diff(block[order], prepend=-1))
    nb = len(starts)
    p = prob.a.shape[1]
    gram = np.zeros((len(grid), nb, p + 1, p + 1))
    for j, cj in enumerate(grid):
        z = (np.column_stack([prob.design(float(cj), e), prob.b]) * weights[:, None])[order]
        gram[j] = np.add.reduceat(z[:, :, None] * z[:, None, :], starts, axis=0)

    def best(pick: np.ndarray) -> tuple[np.ndarray, float]:
        g = np.tensordot(pick, gram, axes=(0, 1))  # (grid, p + 1, p + 1)
        thetas = np.linalg.solve(g[:, :p, :p], g[:, :p, p][..., None])[..., 0]
        costs = g[:, p, p] - np.einsum("ij,ij->i", g[:, :p, p], thetas)
        j = int(np.argmin(costs))
        cj = float(grid[j])
        if 0 < j < len(grid) - 1:
            y0, y1, y2 = costs[j - 1: j + 2]
            den = y0 - 2 * y1 + y2
            if den > 0:
                cj += 0.5 * (y0 - y2) / den * float(grid[j + 1] - grid[j])
        return thetas[j], cj

    c_grid = best(np.ones(nb))[1]
    rng = np.random.default_rng(seed)
    out = np.zeros((n, p + 1))
    for i in range(n):
        theta, cj = best(np.bincount(rng.integers(0, nb, nb), minlength=nb).astype(float))
        out[i, :p], out[i, p] = theta, c + (cj - c_grid)
        if progress is not None:
            progress(i + 1, n)
    return out
