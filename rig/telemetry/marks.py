"""Marks on the live view's time axes: faults, overruns, live ``set`` changes and the
reference profile's segment edges, as vertical lines.

Every time-series view gets a line at each fault, set and segment edge (the overruns only the
timing views, where they belong, not to clutter the positions of a loaded machine), and the
event strip :data:`STRIP` one lane per kind (:data:`KINDS`). A line is an entity
``<view>/marks/<kind>`` with, at the mark's time, two scalars (its low and high end) and an
empty one, which ends it (the viewer draws a series' points in order and breaks the line at an
empty value); its aggregation is off, or the viewer would average the values at one time.

The height of a line is the range of its view's data from :data:`BEFORE` s before to
:data:`AFTER` s after the mark (:class:`Spans`: the low and high end per block of
:data:`BLOCK` rows), the fixed range of a capped view, or its lane in the strip; so a mark is
written once the data has reached :data:`AFTER` s past it, or when the recording closes. The
marks ready are written together, at most once per :data:`PACE` s of data (one
``send_columns`` per entity and kind: a burst of overruns costs a few calls, not a few per
overrun). All of it runs in the Rerun writer (its process, for a run), never in a tick.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np


class Kind(NamedTuple):
    """One kind of mark: its name, what it means, its colour, its lane of the strip and
    whether every time-series view shows it (else only :data:`TIMING_VIEWS`)."""

    name: str
    label: str
    color: tuple[int, int, int]
    lane: int
    everywhere: bool


KINDS: tuple[Kind, ...] = (
    Kind("fault", "fault", (255, 50, 50), 3, True),
    Kind("set", "live set", (235, 235, 235), 2, True),
    Kind("segment", "profile segment edge", (140, 140, 140), 1, True),
    Kind("overrun", "overrun or missed ticks", (255, 200, 0), 0, False),
)
"""The kinds of marks, in the strip's lanes from the top."""

EVENT_KINDS = {"fault": "fault", "error": "fault", "set": "set", "overrun": "overrun",
               "missed": "overrun"}
"""Event kind (``Telemetry.event``) -> kind of mark; other events get none."""

STRIP = "marks"
"""Entity (and view origin) of the event strip: ``marks/<kind>``, lane ``lane`` of each kind
from ``lane + 0.1`` to ``lane + 0.9``."""

TIMING_VIEWS = ("late", "timing")
"""Views that also mark the overruns."""

BEFORE, AFTER = 1.0, 0.5
"""Seconds of data before and after a mark whose range the mark spans."""

BLOCK = 100
"""Rows per block of :class:`Spans`."""

PACE = 0.5
"""Seconds of data between two writes of the marks ready."""

_KIND = {k.name: k for k in KINDS}


def strip_title() -> str:
    """The strip's title: what each colour marks."""
    colors = {(255, 50, 50): "red", (235, 235, 235): "white", (140, 140, 140): "grey",
              (255, 200, 0): "amber"}
    return "events: " + ", ".join(f"{k.label} ({colors[k.color]})" for k in KINDS)


def segment_edges(table: object) -> list[float]:
    """The times (s) where a ``[reference]`` profile's segments begin, and where its last one
    ends (from the log's ``reference`` table: ``t0``, ``t1`` per segment); [] without one."""
    if not isinstance(table, list):
        return []
    edges = {float(s["t0"]) for s in table if isinstance(s, dict) and "t0" in s}
    if table and isinstance(table[-1], dict) and math.isfinite(float(table[-1].get("t1", 0))):
        edges.add(float(table[-1]["t1"]))
    return sorted(edges)


class Spans:
    """Low and high end of each view's data, per block of :data:`BLOCK` rows."""

    def __init__(self, n: int) -> None:
        self.n = n
        self._t0: list[np.ndarray] = []
        self._t1: list[np.ndarray] = []
        self._lo: list[np.ndarray] = []
        self._hi: list[np.ndarray] = []
        self.end = -math.inf
        """The latest time seen."""

    def add(self, t: np.ndarray, values: Sequence[np.ndarray]) -> None:
        """A batch: the tick times and each view's values (rows x lines, in its unit)."""
        if not len(t):
            return
        at = np.arange(0, len(t), BLOCK)
        self._t0.append(t[at])
        self._t1.append(t[np.minimum(at + BLOCK, len(t)) - 1])
        lo = np.empty((len(at), self.n))
        hi = np.empty((len(at), self.n))
        for i, v in enumerate(values):
            lo[:, i] = np.fmin.reduceat(np.fmin.reduce(v, axis=1), at)
            hi[:, i] = np.fmax.reduceat(np.fmax.reduce(v, axis=1), at)
        self._lo.append(lo)
        self._hi.append(hi)
        self.end = max(self.end, float(t[-1]))

    def around(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Each view's low and high end from ``t - BEFORE`` to ``t + AFTER`` (NaN: no data)."""
        if len(self._t0) > 1:  # one array of blocks (rows arrive in time order)
            self._t0, self._t1, self._lo, self._hi = ([np.concatenate(x)] for x in (
                self._t0, self._t1, self._lo, self._hi))
        if not self._t0:
            return np.full(self.n, np.nan), np.full(self.n, np.nan)
        a = int(np.searchsorted(self._t1[0], t - BEFORE, side="left"))
        b = int(np.searchsorted(self._t0[0], t + AFTER, side="right"))
        if b <= a:
            return np.full(self.n, np.nan), np.full(self.n, np.nan)
        return (np.fmin.reduce(self._lo[0][a:b], axis=0),
                np.fmax.reduce(self._hi[0][a:b], axis=0))


class MarkLog:
    """The marks of one recording (see the module docstring): ``add`` a mark, ``ticks`` after
    every batch sent (writes the marks the data has passed), ``close`` at the end."""

    def __init__(self, rec: Any, views: Sequence[str], caps: Mapping[str, tuple[float, float]],
                 tick_at: Callable[[float], int], timeline: str) -> None:
        self.rec, self.views, self.caps, self.tick_at = rec, list(views), caps, tick_at
        self.timeline = timeline
        """The duration timeline of the tick times (``tick`` is the sequence one)."""
        self.spans = Spans(len(self.views))
        self.pending: list[tuple[float, str]] = []
        self._due = -math.inf
        """Data time of the next write of the marks ready."""
        self._styled: set[str] = set()

    def add(self, t: float, kind: str) -> None:
        """A mark of ``kind`` (:data:`KINDS`) at tick time ``t`` (s)."""
        if kind in _KIND and math.isfinite(t):
            self.pending.append((float(t), kind))

    def event(self, t: float, kind: str) -> None:
        """The mark of an event of this kind (:data:`EVENT_KINDS`), if it has one."""
        if kind in EVENT_KINDS:
            self.add(t, EVENT_KINDS[kind])

    def ticks(self, t: np.ndarray, values: Sequence[np.ndarray]) -> None:
        """A batch sent: the tick times and each view's values (in ``views`` order)."""
        self.spans.add(t, values)
        if self.spans.end >= self._due:
            self._due = self.spans.end + PACE
            self._write(closing=False)

    def close(self) -> None:
        """Write every mark still pending but those past the data's end (the segment edges
        of a profile the run did not reach: it ended early, by a fault or its duration)."""
        self.pending = [m for m in self.pending if m[0] <= self.spans.end]
        self._write(closing=True)

    def _write(self, closing: bool) -> None:
        ready = [m for m in self.pending if closing or m[0] + AFTER <= self.spans.end]
        if not ready:
            return
        self.pending = [m for m in self.pending if m not in ready]
        for kind in KINDS:
            times = [t for t, k in ready if k == kind.name]
            if times:
                self._lines(kind, times)

    def _lines(self, kind: Kind, times: list[float]) -> None:
        """One ``send_columns`` per view (and the strip) for the marks of one kind."""
        ends: dict[str, list[tuple[float, float, float]]] = {}
        for t in times:
            lo, hi = self.spans.around(t)
            for i, view in enumerate(self.views):
                if not (kind.everywhere or view in TIMING_VIEWS):
                    continue
                a, b = self.caps.get(view, (lo[i], hi[i]))
                if math.isfinite(a) and math.isfinite(b):
                    pad = 0.0 if b > a else (0.05 * max(abs(a), abs(b)) or 1.0)
                    ends.setdefault(f"{view}/marks/{kind.name}", []).append((t, a - pad, b + pad))
            ends.setdefault(f"{STRIP}/{kind.name}", []).append(
                (t, kind.lane + 0.1, kind.lane + 0.9))
        for entity, lines in ends.items():
            self._send(entity, kind, lines)

    def _send(self, entity: str, kind: Kind, lines: Iterable[tuple[float, float, float]]) -> None:
        import rerun as rr

        if entity not in self._styled:
            self._styled.add(entity)
            self.rec.log(entity, rr.SeriesLines(colors=[kind.color], widths=[1.5],
                                                names=[kind.label], aggregation_policy="off"),
                         static=True)
        lines = list(lines)
        t = np.repeat([line[0] for line in lines], 3)
        ticks = np.repeat([self.tick_at(line[0]) for line in lines], 3).astype(np.int64)
        ends = np.array([(a, b) for _, a, b in lines], dtype=np.float64).ravel()
        self.rec.send_columns(
            entity, indexes=[rr.TimeColumn("tick", sequence=ticks),
                             rr.TimeColumn(self.timeline, duration=t)],
            columns=rr.Scalars.columns(scalars=ends).partition([1, 1, 0] * len(lines)))
