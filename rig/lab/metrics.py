"""Run metrics: pure functions on numpy arrays of a run (from ``RunResult`` or an MCAP log).

Positions in m, force in N, time in s. The setpoint band of the paper's comparison is ±0.5 mm.
The setpoint ``x2d`` of the error metrics is a number or the per-tick setpoint (an array the
length of the run: a profile, live changes), the error of each tick taken against its own.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt

from ecp210.control.profile import MOVING

BAND = 5e-4
"""Settling band around x2d (m)."""

SETTLE_LIMIT = 2.0
"""A step of a reference profile settles when it enters the band this soon (s) and stays."""

Goal = float | npt.NDArray[np.float64]
"""A setpoint: one value, or one per tick."""


def _dt(t: np.ndarray) -> float:
    return float(np.median(np.diff(t))) if len(t) > 1 else 0.0


def settle_time(t: np.ndarray, x2: np.ndarray, x2d: Goal, band: float = BAND) -> float:
    """Time of the last entry of x2 into ``x2d ± band`` after which it stays (s since ``t[0]``);
    ``nan`` when the last sample is outside the band."""
    out = np.flatnonzero(np.abs(np.asarray(x2) - x2d) > band)
    if len(out) == 0:
        return 0.0
    i = out[-1] + 1
    return float(t[i] - t[0]) if i < len(t) else math.nan


def steady_error(t: np.ndarray, x2: np.ndarray, x2d: Goal, window: float = 1.0,
                 dt: float | None = None) -> float:
    """Mean |x2 − x2d| over the last ``window`` seconds (m); ``dt``: the median tick of ``t``
    if the caller has it."""
    if len(t) == 0:
        return math.nan
    sel = t >= t[-1] - window + 0.5 * (_dt(t) if dt is None else dt)
    return float(np.mean(np.abs(np.asarray(x2)[sel] - np.broadcast_to(x2d, len(t))[sel])))


def overshoot(x2: np.ndarray, x2d: Goal) -> float:
    """Largest excursion of x2 past x2d, in the direction of the step from ``x2[0]`` to the
    last setpoint (m, >= 0)."""
    x2 = np.asarray(x2)
    if len(x2) == 0:
        return math.nan
    direction = 1.0 if np.broadcast_to(x2d, len(x2))[-1] >= x2[0] else -1.0
    return float(max(0.0, np.max(direction * (x2 - x2d))))


def u_rms(u: np.ndarray) -> float:
    """Root mean square of the force (N)."""
    return float(np.sqrt(np.mean(np.square(u)))) if len(u) else math.nan


def u_max(u: np.ndarray) -> float:
    """Largest |u| (N)."""
    return float(np.max(np.abs(u))) if len(u) else math.nan


def chattering(t: np.ndarray, u: np.ndarray) -> float:
    """Total variation of u per second, ``Σ|Δu| / T`` (N/s)."""
    span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    return float(np.sum(np.abs(np.diff(u)))) / span if span > 0 else math.nan


def actuator_work(x1: np.ndarray, u: np.ndarray) -> float:
    """Mechanical work of the actuator on cart 1, ``Σ |u_k (x1_{k+1} − x1_k)|`` (J): the force
    computed at a tick is held until the next one, over which cart 1 moves."""
    return float(np.sum(np.abs(u[:-1] * np.diff(x1)))) if len(u) > 1 else 0.0


def time_stuck(t: np.ndarray, x1: np.ndarray, x2: np.ndarray, window: float = 0.02,
               tol: float = 1e-6, dt: float | None = None) -> float:
    """Time both carts stand still (s): a sample counts when neither position moves more than
    ``tol`` over the next ``window`` seconds. Logs hold no true velocity; ``tol`` below one
    encoder count (4.4 µm) means "no count changed". ``dt``: as :func:`steady_error`'s."""
    dt = _dt(t) if dt is None else dt
    if dt <= 0:
        return 0.0
    m = max(1, round(window / dt))
    if len(t) <= m:
        return 0.0
    x1, x2 = np.asarray(x1), np.asarray(x2)
    still = (np.abs(x1[m:] - x1[:-m]) <= tol) & (np.abs(x2[m:] - x2[:-m]) <= tol)
    return float(np.count_nonzero(still)) * dt


def missed_ticks(seq: np.ndarray) -> int:
    """Grid points skipped, from the gaps of the tick number ``seq`` of the records."""
    d = np.diff(np.asarray(seq, dtype=np.int64))
    return int(np.sum(d[d > 1] - 1))


def percentiles(x: np.ndarray) -> dict[str, float]:
    """p50, p99, p99.9 and max of ``x`` (nan when empty)."""
    if len(x) == 0:
        return dict.fromkeys(("p50", "p99", "p99.9", "max"), math.nan)
    p = np.percentile(x, (50.0, 99.0, 99.9))
    return {"p50": float(p[0]), "p99": float(p[1]), "p99.9": float(p[2]),
            "max": float(np.max(x))}


@dataclass(frozen=True)
class RunMetrics:
    """The metrics table of one run (issue 7's report uses the same)."""

    settle_time: float
    steady_error: float
    overshoot: float
    u_rms: float
    u_max: float
    chattering: float
    time_stuck: float
    faults: int
    missed: int
    energy: float = math.nan
    """:func:`actuator_work` (J)."""

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def run_metrics(ticks: Mapping[str, np.ndarray], x2d: Goal | None = None,
                band: float = BAND) -> RunMetrics:
    """All metrics from the tick columns (``t x1 x2 u fault seq``); ``x2d`` default: the
    per-tick ``x2d`` column."""
    t, x1, x2, u = (np.asarray(ticks[k], dtype=float) for k in ("t", "x1", "x2", "u"))
    if x2d is None:
        x2d = np.asarray(ticks["x2d"], dtype=float)
    fault = np.asarray(ticks.get("fault", np.zeros(len(t))))
    dt = _dt(t)
    return RunMetrics(
        settle_time=settle_time(t, x2, x2d, band),
        steady_error=steady_error(t, x2, x2d, dt=dt),
        overshoot=overshoot(x2, x2d),
        u_rms=u_rms(u),
        u_max=u_max(u),
        chattering=chattering(t, u),
        time_stuck=time_stuck(t, x1, x2, dt=dt),
        faults=int(np.count_nonzero(np.diff(np.concatenate(([0.0], fault))) > 0)),
        missed=missed_ticks(ticks["seq"]) if "seq" in ticks else 0,
        energy=actuator_work(x1, u),
    )


@dataclass(frozen=True)
class SegmentMetrics:
    """One segment of a reference profile (control/profile.py): a step or hold settles
    (``settle_time``, ``steady_error``, ``overshoot``; the tracking fields are nan), a ramp,
    sine, chirp, move or waypoint segment is tracked (``rms_error``, ``peak_error`` of
    x2 − x2d; the settling fields are nan). Positions in m, times in s."""

    index: int
    kind: str
    t0: float
    t1: float
    """End of the segment, or of the run when it ends first."""
    target: float
    """The value a step holds, or where a move ends."""
    settle_time: float = math.nan
    """Since ``t0``, into ``target ± BAND`` until ``t1`` (nan: not settled by then)."""
    steady_error: float = math.nan
    """Mean |x2 − target| over the segment's last second."""
    overshoot: float = math.nan
    rms_error: float = math.nan
    peak_error: float = math.nan

    @property
    def settled(self) -> bool:
        """A step or hold in the band within :data:`SETTLE_LIMIT` of its start."""
        return math.isfinite(self.settle_time) and self.settle_time <= SETTLE_LIMIT

    def to_dict(self) -> dict[str, float | str | int]:
        return asdict(self)

    def describe(self) -> str:
        """One line (mm, s) for the end-of-run summary."""
        head = f"segment {self.index} {self.kind} from {self.t0:g} s to {self.target * 1e3:.2f} mm"
        if self.kind in MOVING:
            return (f"{head}: tracking rms {self.rms_error * 1e3:.3f} mm, peak "
                    f"{self.peak_error * 1e3:.3f} mm")
        settle = ("not settled" if not math.isfinite(self.settle_time) else
                  f"{self.settle_time:.3f} s" + ("" if self.settled else
                                                 f" (> {SETTLE_LIMIT:g} s)"))
        return (f"{head}: settle (±0.5 mm) {settle}, steady error "
                f"{self.steady_error * 1e3:.3f} mm, overshoot {self.overshoot * 1e3:.3f} mm")


def segment_metrics(ticks: Mapping[str, np.ndarray], segments: Sequence[Mapping[str, object]],
                    band: float = BAND) -> list[SegmentMetrics]:
    """The metrics of each reference segment (``kind``, ``t0``, ``t1``, ``target`` as the
    log's ``reference`` entry holds them) from the tick columns ``t``, ``x2`` and ``x2d`` (a
    step is measured against ``target`` where the log has no ``x2d``); segments the run did
    not reach are left out."""
    t = np.asarray(ticks["t"], dtype=float)
    x2 = np.asarray(ticks["x2"], dtype=float)
    x2d = np.asarray(ticks["x2d"], dtype=float) if "x2d" in ticks else None
    out: list[SegmentMetrics] = []
    for n, seg in enumerate(segments, start=1):
        t0, t1 = float(seg["t0"]), float(seg["t1"])  # type: ignore[arg-type]
        sel = (t >= t0 - 1e-9) & (t < t1 - 1e-9)
        if not np.any(sel):
            continue
        kind, target = str(seg["kind"]), float(seg["target"])  # type: ignore[arg-type]
        ts, xs = t[sel], x2[sel]
        end = min(t1, float(ts[-1]) + _dt(t))
        if kind in MOVING:
            if x2d is None:
                continue
            e = xs - x2d[sel]
            out.append(SegmentMetrics(n, kind, t0, end, target,
                                      rms_error=float(np.sqrt(np.mean(e * e))),
                                      peak_error=float(np.max(np.abs(e)))))
        else:
            goal = target if x2d is None else x2d[sel]
            out.append(SegmentMetrics(n, kind, t0, end, target,
                                      settle_time=settle_time(ts, xs, goal, band),
                                      steady_error=steady_error(ts, xs, goal),
                                      overshoot=overshoot(xs, goal)))
    return out
