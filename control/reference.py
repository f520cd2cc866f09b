"""The setpoint of a run: the cart-2 setpoint x2d as a function of time, and x1d.

A :class:`Reference` places the segments of a profile (control/profile.py: steps, holds,
ramps, cubic and minimum-jerk moves, sines, chirps, CSV waypoints) end to end from t = 0 and
evaluates the current one per tick in closed form, with a cursor that moves forward with time;
constant segments hand back one precomputed :class:`Setpoint`, so the paper's constant step
costs a few comparisons a tick (docs/benchmarks.md, control). :func:`check_reference` bounds a
profile by the rig's limits.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, NamedTuple

from ecp210.control.model import Mechanics, push_force, sign, x1d_at_rest, x1d_for_motion
from ecp210.control.profile import SHAPES, Segment, segments_from_profile
from ecp210.errors import ConfigError

if TYPE_CHECKING:
    from ecp210.control.settings import ReferenceSettings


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
            prev = end if end and not s.constant and s.kind not in SHAPES else side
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
                    v_max: float, a_max: float, either_side: bool = False) -> None:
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
    either_side : bool
        Cart 1 may rest on either side of cart 2 at a constant segment (x2d ± c/2,
        ``[controller] geometry = "state"``), not only on the planned one.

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
        if seg.constant and either_side:
            l1, h1 = lo - 0.5 * m.c, hi + 0.5 * m.c
        elif seg.constant:
            l1 = h1 = ref.fixed[n - 1].x1d  # type: ignore[union-attr]
        else:
            reach = 0.5 * m.c + ((m.m2 * a + m.sigma02 * v + m.fc2) / m.k if m.k else 0.0)
            l1, h1 = lo - reach, hi + reach
        if l1 < x1[0] or h1 > x1[1]:
            raise ConfigError(f"{where} puts cart 1 at x1d in [{l1:g}, {h1:g}] m, outside "
                              f"the [safety] travel window [{x1[0]:g}, {x1[1]:g}] m")
