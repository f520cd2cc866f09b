"""Reference profiles: the cart-2 setpoint x2d as a function of time, and x1d by (9)/(10).

A profile is a sequence of segments, written ``KIND:ARGS@SECONDS`` and separated by commas
(the same text in ``[reference] profile`` and ``ecp210 run --reference``)::

    0.01@4, 0.02@4, 0.03@4              steps to 10, 20, 30 mm, 4 s each
    minjerk:0.02@1.5, hold@3            a minimum-jerk move to 20 mm in 1.5 s, held 3 s
    sine:0.002/0.5@8, chirp:0.002/0.2/2@10, csv:waypoints.csv

Kinds: ``step:X@T`` (or just ``X@T``: jump to X, dwell T), ``hold@T`` (keep the value),
``ramp:X@T`` (straight line to X in T), ``cubic:X@T`` and ``minjerk:X@T`` (point-to-point
moves: the cubic ``3r² − 2r³`` and the minimum-jerk quintic ``10r³ − 15r⁴ + 6r⁵`` of r = τ/T,
both at rest at each end), ``sine:A/F@T`` (``x0 + A sin 2πFτ``), ``chirp:A/F0/F1@T`` (the
frequency swept linearly from F0 to F1 Hz), ``csv:PATH`` (time/position waypoints, joined by a
shape-preserving cubic, PCHIP: no overshoot between waypoints, continuous velocity). Every
segment starts from the value the previous one ends at (the first one from ``start``); sines
oscillate around it. The sequence runs ``repeat`` times, then its last value is held.

Evaluation is closed-form per tick (a polynomial or a sine of the time in the segment), with a
cursor that moves forward with time; constant segments hand back one precomputed
:class:`Setpoint`, so the paper's constant step costs a few comparisons a tick
(docs/benchmarks.md, control).
"""

from __future__ import annotations

import bisect
import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

from ecp210.control.model import Mechanics, push_force, sign, x1d_at_rest, x1d_for_motion
from ecp210.errors import ConfigError

if TYPE_CHECKING:
    from ecp210.control.settings import ReferenceSettings

MOVING = ("ramp", "cubic", "minjerk", "sine", "chirp", "csv")
"""Kinds whose metric is tracking (RMS and peak error); steps and holds settle instead."""

_SHAPES = ("ramp", "cubic", "minjerk")
_KINDS = ("step", "hold", *_SHAPES, "sine", "chirp", "csv")


class Setpoint(NamedTuple):
    """The reference at one instant (m, m/s, m/s²); ``v``, ``a`` are the derivatives of x2d,
    taken for x1d's too. At rest x1d = x2d ± c/2 on the side cart 1 last pushed from
    (:func:`~ecp210.control.model.x1d_at_rest`; the map (9)/(10) for the first step from 0);
    while the setpoint moves, the cart-1 position that pushes cart 2 along
    (:func:`~ecp210.control.model.x1d_for_motion`: it changes side of the backlash gap, a
    jump of ~c, where the force cart 2 needs changes sign)."""

    x1d: float
    x2d: float
    v: float
    a: float


@dataclass(frozen=True)
class Segment:
    """One piece of a profile over ``[0, duration]`` of its own time τ, starting at ``x0``.

    ``kind`` is one of the profile kinds; ``target`` the value it moves to (steps, moves),
    ``amp``/``f0``/``f1`` the sine's, ``knots``/``coef`` the waypoints' cubic pieces (time
    from the segment start, and ``(c3, c2, c1, c0)`` per piece).
    """

    kind: str
    duration: float
    x0: float
    target: float = 0.0
    amp: float = 0.0
    f0: float = 0.0
    f1: float = 0.0
    knots: tuple[float, ...] = ()
    coef: tuple[tuple[float, float, float, float], ...] = ()

    @property
    def constant(self) -> bool:
        return self.kind in ("step", "hold")

    def eval(self, tau: float) -> tuple[float, float, float]:
        """Position, velocity and acceleration at τ seconds into the segment (τ clipped to
        ``[0, duration]``)."""
        k = self.kind
        T = self.duration
        tau = 0.0 if tau < 0.0 else (T if tau > T else tau)
        if k == "step" or k == "hold":
            return self.target, 0.0, 0.0
        if k in _SHAPES:
            r = tau / T
            d = self.target - self.x0
            if k == "ramp":
                s, s1, s2 = r, 1.0, 0.0
            elif k == "cubic":
                s, s1, s2 = r * r * (3.0 - 2.0 * r), 6.0 * r * (1.0 - r), 6.0 - 12.0 * r
            else:
                s = r * r * r * (10.0 + r * (-15.0 + 6.0 * r))
                s1 = 30.0 * r * r * (1.0 - r) * (1.0 - r)
                s2 = 60.0 * r * (1.0 + r * (-3.0 + 2.0 * r))
            return self.x0 + d * s, d * s1 / T, d * s2 / (T * T)
        if k == "csv":
            knots = self.knots
            i = min(max(bisect.bisect_right(knots, tau) - 1, 0), len(self.coef) - 1)
            c3, c2, c1, c0 = self.coef[i]
            u = tau - knots[i]
            return (((c3 * u + c2) * u + c1) * u + c0, (3.0 * c3 * u + 2.0 * c2) * u + c1,
                    6.0 * c3 * u + 2.0 * c2)
        w0 = 2.0 * math.pi * self.f0
        dw = 2.0 * math.pi * (self.f1 - self.f0) / T
        phase = tau * (w0 + 0.5 * dw * tau)
        w = w0 + dw * tau
        s, c = math.sin(phase), math.cos(phase)
        return self.x0 + self.amp * s, self.amp * w * c, self.amp * (dw * c - w * w * s)

    @property
    def end(self) -> float:
        """The value at τ = duration (where the next segment starts)."""
        return self.eval(self.duration)[0] if math.isfinite(self.duration) else self.target

    def span(self) -> tuple[float, float]:
        """Lowest and highest value over the segment (a sine's whole swing ``x0 ± A``)."""
        if self.constant:
            return self.target, self.target
        if self.kind in _SHAPES:
            return min(self.x0, self.target), max(self.x0, self.target)
        if self.kind == "csv":  # PCHIP is monotone between waypoints
            ends = [c[3] for c in self.coef] + [self.end]
            return min(ends), max(ends)
        return self.x0 - abs(self.amp), self.x0 + abs(self.amp)

    def peaks(self) -> tuple[float, float]:
        """Largest |velocity| and |acceleration| over the segment (m/s, m/s²): exact for the
        moves, sines and waypoint cubics; for a chirp the bound ``A ω_max`` and
        ``A (ω_max² + |ω̇|)``. A step's jump and a ramp's corners are not counted (a step is
        the controller's transient; use cubic or minjerk for a move with bounded
        acceleration)."""
        k, T = self.kind, self.duration
        d = abs(self.target - self.x0)
        if self.constant:
            return 0.0, 0.0
        if k == "ramp":
            return d / T, 0.0
        if k == "cubic":
            return 1.5 * d / T, 6.0 * d / (T * T)
        if k == "minjerk":
            return 1.875 * d / T, 10.0 / math.sqrt(3.0) * d / (T * T)
        if k == "csv":
            vmax = amax = 0.0
            for (c3, c2, c1, _), t0, t1 in zip(self.coef, self.knots, self.knots[1:],
                                              strict=False):
                h = t1 - t0
                cand = [0.0, h]
                if c3 != 0.0 and 0.0 < -c2 / (3.0 * c3) < h:
                    cand.append(-c2 / (3.0 * c3))
                vmax = max(vmax, *(abs((3.0 * c3 * u + 2.0 * c2) * u + c1) for u in cand))
                amax = max(amax, abs(2.0 * c2), abs(6.0 * c3 * h + 2.0 * c2))
            return vmax, amax
        a = abs(self.amp)
        wmax = 2.0 * math.pi * max(self.f0, self.f1)
        if k == "sine":
            return a * wmax, a * wmax * wmax
        return a * wmax, a * (wmax * wmax + 2.0 * math.pi * abs(self.f1 - self.f0) / T)


def _number(text: str, what: str, item: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not math.isfinite(v):
        raise ConfigError(f"reference segment {item!r}: {what} {text!r} is not a finite number")
    return v


def parse_item(item: str) -> tuple[str, tuple[float, ...], float, str]:
    """One ``KIND:ARGS@SECONDS`` item as ``(kind, numbers, seconds, path)`` (syntax only)."""
    kind, sep, rest = item.partition(":")
    if not sep:  # 'X@T' is a step, 'hold@T' a hold
        kind, rest = ("hold", item[4:]) if item.startswith("hold") else ("step", item)
    kind = kind.strip()
    if kind not in _KINDS:
        raise ConfigError(f"reference segment {item!r}: unknown kind {kind!r}; allowed: "
                          f"{', '.join(_KINDS)} (KIND:ARGS@SECONDS)")
    if kind == "csv":
        path = rest.strip()
        if not path:
            raise ConfigError(f"reference segment {item!r}: csv needs a file, csv:PATH")
        return kind, (), math.nan, path
    args, at, secs = rest.rpartition("@")
    if not at:
        raise ConfigError(f"reference segment {item!r}: no duration; write {kind}:ARGS@SECONDS")
    seconds = _number(secs, "duration", item)
    if seconds <= 0.0:
        raise ConfigError(f"reference segment {item!r}: duration {secs!r} must be > 0 s")
    want = {"step": 1, "hold": 0, "ramp": 1, "cubic": 1, "minjerk": 1, "sine": 2, "chirp": 3}
    parts = args.split("/") if args.strip() else []
    if len(parts) != want[kind]:
        form = {0: "hold@T", 1: f"{kind}:X@T", 2: "sine:A/F@T", 3: "chirp:A/F0/F1@T"}
        raise ConfigError(f"reference segment {item!r}: expected {form[want[kind]]} (m, Hz, s)")
    nums = tuple(_number(p.strip(), "value", item) for p in parts)
    if kind in ("sine", "chirp") and any(f <= 0.0 for f in nums[1:]):
        raise ConfigError(f"reference segment {item!r}: frequencies must be > 0 Hz")
    return kind, nums, seconds, ""


def parse_profile(text: str) -> list[tuple[str, tuple[float, ...], float, str]]:
    """The items of a profile text (syntax only; ``""`` is no profile)."""
    items = [p.strip() for p in text.split(",")]
    if text.strip() and not all(items):
        raise ConfigError(f"reference profile {text!r}: an empty segment between commas")
    return [parse_item(p) for p in items if p]


def read_waypoints(path: str | Path) -> tuple[list[float], list[float]]:
    """The waypoints of a CSV file.

    Parameters
    ----------
    path : str or Path
        Rows ``time, x2d`` (s, m), an optional header row first, blank lines skipped; times
        start at 0 and strictly increase, at least two rows.

    Returns
    -------
    (list of float, list of float)
        The times and the positions.

    Raises
    ------
    ConfigError
        One line naming the file and the row: unreadable, not two finite numbers, a first
        time other than 0, a time that does not increase, fewer than two rows.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"reference csv {str(path)!r}: cannot read "
                          f"({getattr(exc, 'strerror', None) or exc})") from None
    ts: list[float] = []
    xs: list[float] = []
    for n, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or all(not c.strip() for c in row):
            continue
        where = f"reference csv {str(path)!r} row {n}"
        if len(row) != 2:
            raise ConfigError(f"{where}: {row!r}: needs two columns, time (s) and x2d (m)")
        try:
            t, x = float(row[0]), float(row[1])
        except ValueError:
            if n == 1 and not ts:
                continue  # header
            raise ConfigError(f"{where}: {row!r}: not two numbers") from None
        if not (math.isfinite(t) and math.isfinite(x)):
            raise ConfigError(f"{where}: {row!r}: not finite")
        if not ts and t != 0.0:
            raise ConfigError(f"{where}: the first time is {t:g} s; waypoints start at 0 s")
        if ts and t <= ts[-1]:
            raise ConfigError(f"{where}: time {t:g} s does not increase (previous {ts[-1]:g} s)")
        ts.append(t)
        xs.append(x)
    if len(ts) < 2:
        raise ConfigError(f"reference csv {str(path)!r}: needs at least two waypoint rows "
                          "(time s, x2d m)")
    return ts, xs


def _pchip(ts: Sequence[float], xs: Sequence[float]) -> tuple[tuple[float, float, float,
                                                                      float], ...]:
    from scipy.interpolate import PchipInterpolator

    c = PchipInterpolator(ts, xs).c
    return tuple((float(c[0, i]), float(c[1, i]), float(c[2, i]), float(c[3, i]))
                 for i in range(c.shape[1]))


def segments_from_profile(text: str, *, start: float = 0.0, repeat: int = 1
                          ) -> list[Segment]:
    """The segments of a profile text.

    Parameters
    ----------
    text : str
        ``KIND:ARGS@SECONDS`` items separated by commas (module docstring).
    start : float
        Value the first segment starts from (m).
    repeat : int
        Times the sequence runs; each segment starts from where the previous one ends,
        across repeats too.

    Returns
    -------
    list of Segment
        In time order (CSV files read and joined by PCHIP here).

    Raises
    ------
    ConfigError
        Malformed text or CSV (one line naming the segment or the file and row).
    """
    items = parse_profile(text)
    csvs = {path: read_waypoints(path) for kind, _, _, path in items if kind == "csv"}
    out: list[Segment] = []
    x = float(start)
    for _ in range(repeat):
        for kind, nums, secs, path in items:
            if kind == "csv":
                ts, xs = csvs[path]
                seg = Segment("csv", ts[-1], xs[0], target=xs[-1], knots=tuple(ts),
                              coef=_pchip(ts, xs))
            elif kind == "hold":
                seg = Segment("hold", secs, x, target=x)
            elif kind in ("step", *_SHAPES):
                seg = Segment(kind, secs, x, target=nums[0])
            else:
                f1 = nums[1] if kind == "sine" else nums[2]
                seg = Segment(kind, secs, x, amp=nums[0], f0=nums[1], f1=f1)
            out.append(seg)
            x = seg.end
    return out


class Reference:
    """The setpoint of a run: segments placed end to end from t = 0, then the last value.

    ``at(t)`` is called once a tick by the controller, with non-decreasing times (a time
    before the current segment restarts the search). :meth:`hold` replaces the rest of the
    profile by a constant step (a live change of ``x2d``).
    """

    def __init__(self, segments: Sequence[Segment], model: Mechanics, *,
                 start: float = 0.0) -> None:
        self.model = model
        self.c = model.c
        self.start = float(start)
        self._set(list(segments) or [Segment("hold", math.inf, start, target=start)])

    @classmethod
    def constant(cls, x2d: float, model: Mechanics) -> Reference:
        """The paper's experiment: ``x2d`` from t = 0 on (the constant step)."""
        return cls([Segment("step", math.inf, x2d, target=x2d)], model)

    def _set(self, segments: list[Segment], t0: list[float] | None = None) -> None:
        """Place ``segments`` at the start times ``t0`` (default: end to end from 0)."""
        if t0 is None:
            t0 = [0.0]
            for s in segments[:-1]:
                t0.append(t0[-1] + s.duration)
        self.segments = segments
        self.t0 = t0
        self.t1 = [*t0[1:], math.inf]  # the last segment's value holds after its end
        self.sides, ends = self._sides()
        self.fixed = [Setpoint(x1d_at_rest(s.target, side, self.c), s.target, 0.0, 0.0)
                      if s.constant else None for s, side in zip(segments, self.sides,
                                                                 strict=True)]
        self.ends = [Setpoint(x1d_at_rest(x, side, self.c), x, 0.0, 0.0) for x, side in ends]
        self.i = 0

    def _sides(self) -> tuple[list[float], list[tuple[float, float]]]:
        """The side of cart 2 where cart 1 rests during each segment (where the setpoint needs
        no force), and each segment's last value with the side after it. Cart 1 rests on the
        side it last pushed from: a step's or a move's direction (the sign of its change,
        the previous side when it has none), a sine's or waypoints' last force. From rest at
        ``start``, a first step to x2d gives sign(x2d − start): (9)/(10) for start = 0."""
        x, prev = self.start, 0.0
        sides: list[float] = []
        ends: list[tuple[float, float]] = []
        for s, a, b in zip(self.segments, self.t0, self.t1, strict=True):
            tau = min(s.duration, b - a)
            last, v, acc = s.eval(tau)
            if s.kind in ("sine", "chirp"):
                side = prev or sign(s.amp)
            else:
                side = sign((s.target if s.constant else s.end) - (x if s.constant else s.x0))
                side = side or prev
            sides.append(side)
            end = sign(push_force(v, acc, self.model)) if tau == s.duration else 0.0
            prev = end if end and not s.constant and s.kind not in _SHAPES else side
            ends.append((last, prev))
            x = last
        return sides, ends

    @property
    def duration(self) -> float:
        """Length of the profile (s; inf for the constant step)."""
        return self.t0[-1] + self.segments[-1].duration

    @property
    def final(self) -> Setpoint:
        """The setpoint once the profile is over (its last value, at rest)."""
        return self.ends[-1]

    def at(self, t: float) -> Setpoint:
        """The setpoint at time ``t`` (s): the same object for every tick of a step or hold,
        a new one per tick of a moving segment."""
        i = self.i
        if t < self.t0[i]:
            i = 0
        t1 = self.t1
        while t >= t1[i]:
            i += 1
        self.i = i
        fixed = self.fixed[i]
        if fixed is not None:
            return fixed
        tau = t - self.t0[i]
        seg = self.segments[i]
        if tau >= seg.duration:
            return self.ends[i]
        x, v, a = seg.eval(tau)
        return Setpoint(x1d_for_motion(x, v, a, self.model, self.sides[i]), x, v, a)

    def hold(self, t: float, x2d: float) -> None:
        """From time ``t`` (s) on, the constant ``x2d`` (m) instead of the rest of the profile
        (``ecp210 set reference.x2d=...``). Call it between ticks (the loop's thread); the
        caller validates ``x2d`` first (``Config.check_setpoint``: the travel windows, as for
        ``[controller] x2d``)."""
        i = max(0, bisect.bisect_right(self.t0, t) - 1)
        keep = i + 1 if t > self.t0[i] else i  # the segment under way runs until t
        self._set([*self.segments[:keep], Segment("step", math.inf, x2d, target=x2d)],
                  [*self.t0[:keep], max(t, 0.0) if keep else 0.0])

    def table(self) -> list[dict[str, float | str]]:
        """The placed segments: ``kind``, ``t0``, ``t1`` (s; the last one ends with its own
        duration, inf for a step held for ever) and ``target`` (the value a step holds, or
        where a move ends), for metrics and the log."""
        return [{"kind": s.kind, "t0": a, "t1": min(b, a + s.duration),
                 "target": s.eval(b - a)[0] if b - a < s.duration else s.end}
                for s, a, b in zip(self.segments, self.t0, self.t1, strict=True)]


def reference_from_settings(settings: ReferenceSettings, x2d: float,
                            model: Mechanics) -> Reference:
    """The run's reference.

    Parameters
    ----------
    settings : ReferenceSettings
        Section ``[reference]``; an empty ``profile`` means the constant step.
    x2d : float
        ``[controller] x2d`` (m), the constant step's value.
    model : Mechanics
        ``[model]``: c for the map (9)/(10), m2, σ02, Fc2, k for x1d while moving.

    Returns
    -------
    Reference
        A fresh one (its cursor at t = 0); CSV files read now.
    """
    if not settings.profile.strip():
        return Reference.constant(x2d, model)
    segs = segments_from_profile(settings.profile, start=settings.start,
                                 repeat=settings.repeat)
    return Reference(segs, model, start=settings.start)


def check_reference(ref: Reference, *, x1: tuple[float, float], x2: tuple[float, float],
                    v_max: float, a_max: float) -> None:
    """Check every segment of a reference against the rig's limits.

    Parameters
    ----------
    ref : Reference
        The profile, as placed.
    x1, x2 : (float, float)
        Travel windows (m) of cart 1 and cart 2 (``[safety]``). x2d must stay inside ``x2``;
        x1d inside ``x1``: the map (9)/(10) at rest, and while the setpoint moves cart 1 on
        either side of cart 2, pushing with at most ``m2 a + σ02 v + Fc2``.
    v_max, a_max : float
        Largest speed (m/s) and acceleration (m/s²) of :meth:`Segment.peaks`.

    Raises
    ------
    ConfigError
        One line naming the first segment (number, kind, start time) that breaks a limit.
    """
    m = ref.model
    for n, (seg, t0) in enumerate(zip(ref.segments, ref.t0, strict=True), start=1):
        where = f"segment {n} ({seg.kind}, from t = {t0:g} s)"
        v, a = seg.peaks()
        if v > v_max:
            raise ConfigError(f"{where} moves at {v:.4g} m/s, beyond [reference] v_max = "
                              f"{v_max:g} m/s")
        if a > a_max:
            raise ConfigError(f"{where} accelerates at {a:.4g} m/s², beyond [reference] "
                              f"a_max = {a_max:g} m/s²")
        lo, hi = seg.span()
        if lo < x2[0] or hi > x2[1]:
            raise ConfigError(f"{where} reaches x2d in [{lo:g}, {hi:g}] m, outside the "
                              f"[safety] travel window of cart 2 [{x2[0]:g}, {x2[1]:g}] m")
        if seg.constant:
            l1 = h1 = ref.fixed[n - 1].x1d  # type: ignore[union-attr]
        else:
            reach = 0.5 * m.c + ((m.m2 * a + m.sigma02 * v + m.fc2) / m.k if m.k else 0.0)
            l1, h1 = lo - reach, hi + reach
        if l1 < x1[0] or h1 > x1[1]:
            raise ConfigError(f"{where} puts cart 1 at x1d in [{l1:g}, {h1:g}] m, outside "
                              f"the [safety] travel window [{x1[0]:g}, {x1[1]:g}] m")
