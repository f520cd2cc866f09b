"""Rerun writer: ticks as columns, events as a text log, the run's blueprint, in the calling
process.

:class:`RerunWriter` buffers ticks and sends them per entity group
(:mod:`ecp210.rig.telemetry.blueprint`) with ``send_columns`` once ``batch`` rows are pending or
``max_delay`` s have passed. Timelines: ``tick`` (sequence = seq) and ``time`` (duration = scheduled
t). ``ecp210 replay`` uses it directly; a run's telemetry uses it through the writer process of
:mod:`ecp210.rig.telemetry.rerun_sink` (the Rerun calls hold the GIL for milliseconds per batch).
Rerun itself is imported only when a writer opens. The writer also draws what is computed from
the rows and events as they pass: the marks (:mod:`~.marks`), the lateness's trailing p99 and
the overrun count (:mod:`~.running`), so a run and its replay show the same.

Modes: ``spawn`` a viewer, ``connect`` to ``addr`` (``rerun+http://host:port/proxy``, default
the local viewer), ``save`` to the ``.rrd`` file ``addr``. Without a display no viewer can be
spawned: the writer says so once and disables itself; the loop goes on.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from ecp210.errors import ConfigError
from ecp210.rig.telemetry.blueprint import (
    COLORS,
    CONSTANTS,
    COUNT,
    DERIVED,
    EVENTS,
    LINEAR,
    RUNNING,
    TIMELINE,
    blueprint,
    color_of,
    counts_overruns,
    layout,
)
from ecp210.rig.telemetry.marks import AFTER, MarkLog
from ecp210.rig.telemetry.running import Count, Trailing

log = logging.getLogger("ecp210.telemetry")

MODES = ("spawn", "connect", "save")
_LEVELS = {"fault": "ERROR", "error": "ERROR", "sink_error": "ERROR", "overrun": "WARN",
           "dropped": "WARN", "malformed": "WARN"}


def headless() -> bool:
    """True on Linux without an X11 or Wayland display (a spawned viewer could not open)."""
    return sys.platform.startswith("linux") and not any(
        os.environ.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"))


def check_options(mode: str, addr: str, batch: int, max_delay: float) -> None:
    """Reject a bad mode, a save without a path, or a bad batching (one line each)."""
    if mode not in MODES:
        raise ConfigError(f"rerun mode {mode!r}: allowed: {', '.join(MODES)}")
    if mode == "save" and not addr:
        raise ConfigError("rerun mode 'save' needs the .rrd path as its address")
    if batch < 1 or max_delay <= 0:
        raise ConfigError(f"Rerun batch = {batch}, max_delay = {max_delay}: "
                          "need batch >= 1 and max_delay > 0")


class RerunWriter:
    """The Rerun calls, in the calling process (see the module docstring)."""

    def __init__(self, mode: str, addr: str = "", *, batch: int = 100, max_delay: float = 0.1,
                 name: str = "ecp210", limits: dict[str, float] | None = None,
                 edges: Sequence[float] = (), live: bool = True) -> None:
        check_options(mode, addr, batch, max_delay)
        self.mode, self.addr, self.batch, self.max_delay, self.name = (
            mode, addr, batch, max_delay, name)
        self.limits = dict(limits or {})
        """Lines to draw (``force_limit`` in N, ``period_us``, the travel windows in m;
        :func:`limits_of`)."""
        self.edges = [float(t) for t in edges]
        """Times (s) of the reference profile's segment edges, marked on the time axes
        (:func:`~.marks.segment_edges`)."""
        self.live = live
        """A live run: each event arrives right after its tick, so the overrun count is
        written as the data passes (a replay sends the events after all ticks: then only at
        the events and the end)."""
        self.enabled = True
        self.why = ""
        """Why it was turned off (:func:`disable`); "" while it runs."""
        self.sent = 0
        """Tick rows sent so far."""
        self._rec: Any = None
        self._pending: list[np.ndarray] = []
        self._npending = 0
        self._last_send = time.monotonic()
        self._prev: np.ndarray | None = None
        self._first: tuple[float, float] | None = None
        self._last: tuple[float, float] | None = None
        self._marks: MarkLog | None = None
        self._running: dict[str, Trailing] = {}
        self._count: Count | None = None
        self._counted: list[tuple[float, int]] = []
        """Points of the overrun count not sent yet (sent with the next batch of rows)."""

    def open(self, fields: tuple[str, ...]) -> None:
        """Start the recording, send the blueprint and the series names."""
        import rerun as rr

        if self.mode == "spawn" and headless():
            disable(self, NO_DISPLAY)
            return
        self.fields = fields
        self._col = {f: i for i, f in enumerate(fields)}
        self._groups, self._phases = layout(fields, self.limits)
        rec = rr.RecordingStream("ecp210")
        bp = blueprint(fields, self.limits)
        try:
            if self.mode == "spawn":
                rec.spawn(default_blueprint=bp)
            elif self.mode == "connect":
                rec.connect_grpc(self.addr or None, default_blueprint=bp)
            else:
                rec.save(self.addr, default_blueprint=bp)
        except Exception as exc:  # the SDK raises RuntimeError/OSError/ValueError variously
            disable(self, f"Rerun {self.mode} {self.addr!r} failed: {exc}")
            return
        rec.send_recording_name(self.name)
        for g in self._groups:
            rec.log(g.entity, rr.SeriesLines(names=list(g.fields), colors=[
                color_of(f, i) for i, f in enumerate(g.fields)]), static=True)
        for p in self._phases:
            rec.log(p.entity, rr.Points2D.from_fields(radii=[-1.5], colors=[COLORS[p.x]]),
                    static=True)
        self._marks = MarkLog(rec, [g.entity for g in self._groups],
                              {g.entity: g.cap for g in self._groups if g.cap}, self._tick_at,
                              TIMELINE)
        for t in self.edges:
            self._marks.add(t, "segment")
        self._running = {d: Trailing() for d in RUNNING
                         if any(d in g.fields for g in self._groups)}
        if counts_overruns(fields):
            self._count = Count()
            rec.log(COUNT.entity, rr.SeriesLines(names=list(COUNT.fields), colors=[
                color_of(f, i) for i, f in enumerate(COUNT.fields)]), static=True)
        self._rec = rec

    def write_ticks(self, rows: np.ndarray) -> None:
        """Buffer a batch; send when ``batch`` rows are pending."""
        if self._rec is None or not len(rows):
            return
        if self._first is None:
            self._first = (float(rows[0, 0]), float(rows[0, 1]))
        self._last = (float(rows[-1, 0]), float(rows[-1, 1]))
        self._pending.append(rows)
        self._npending += len(rows)
        if self._npending >= self.batch:
            self._send()

    def write_event(self, t: float, kind: str, text: str, wall_ns: int) -> None:
        """A text-log row at the event's time and (interpolated) tick."""
        if self._rec is None:
            return
        import rerun as rr

        self._rec.set_time(TIMELINE, duration=float(t) if np.isfinite(t) else 0.0)
        self._rec.set_time("tick", sequence=self._tick_at(t))
        self._rec.log(EVENTS, rr.TextLog(f"{kind}: {text}", level=_LEVELS.get(kind, "INFO")))
        if self._marks is not None:
            self._marks.event(t, kind)
        if kind == "overrun" and self._count is not None and np.isfinite(t):
            self._counted += self._count.event(t)

    def flush(self) -> None:
        """Send pending rows that have waited ``max_delay``."""
        if self._rec is not None and time.monotonic() - self._last_send >= self.max_delay:
            self._send()

    def close(self) -> None:
        """Send what is pending, flush the stream and close it (the .rrd gets its footer)."""
        rec = self._rec
        if rec is None:
            return
        self._send()
        if self._marks is not None:
            self._marks.close()
        if self._count is not None and self._last is not None:
            self._log_count(self._count.at(self._last[1], force=True))
        self._rec = None
        try:
            rec.flush(timeout_sec=10.0)
        except RuntimeError as exc:  # e.g. the viewer went away
            log.warning("ecp210: Rerun flush failed: %s", exc)
        rec.disconnect()

    def _tick_at(self, t: float) -> int:
        """The tick of time ``t``, interpolated between the first and last rows seen."""
        if self._first is None or self._last is None:
            return 0
        (s0, t0), (s1, t1) = self._first, self._last
        if not np.isfinite(t) or t1 <= t0:
            return int(s1)
        return round(s0 + (t - t0) * (s1 - s0) / (t1 - t0))

    def _send(self) -> None:
        """One ``send_columns`` per entity for everything pending."""
        self._last_send = time.monotonic()
        if not self._npending or self._rec is None:
            return
        import rerun as rr

        rows = np.concatenate(self._pending) if len(self._pending) > 1 else self._pending[0]
        self._pending, self._npending = [], 0
        seq, t = rows[:, 0], rows[:, 1]
        cols = self._columns(rows)
        index = [rr.TimeColumn("tick", sequence=seq.astype(np.int64)),
                 rr.TimeColumn(TIMELINE, duration=t)]
        spans = []
        for g in self._groups:
            values = np.column_stack([cols(f) for f in g.fields]) * g.scale
            self._rec.send_columns(g.entity, indexes=index,
                                   columns=rr.Scalars.columns(scalars=values))
            spans.append(values)
        for p in self._phases:
            xy = np.column_stack([cols(p.x) * p.x_scale, cols(p.y) * p.y_scale])
            self._rec.send_columns(p.entity, indexes=index,
                                   columns=rr.Points2D.columns(positions=xy))
        self.sent += len(rows)
        self._prev = rows[-1]
        if self._marks is not None:
            self._marks.ticks(t, spans)
        if self._count is not None:
            first = self._count.last == -np.inf
            if first or self.live:
                self._log_count(self._count.at(float(t[0]) if first else float(t[-1]) - AFTER))

    def _log_count(self, points: list[tuple[float, int]]) -> None:
        """Points (time, count) of the overrun count, after those the events left."""
        points, self._counted = self._counted + points, []
        if not points or self._rec is None:
            return
        import rerun as rr

        t = np.array([p[0] for p in points])
        self._rec.send_columns(
            COUNT.entity, indexes=[
                rr.TimeColumn("tick", sequence=np.array([self._tick_at(x) for x in t],
                                                        dtype=np.int64)),
                rr.TimeColumn(TIMELINE, duration=t)],
            columns=rr.Scalars.columns(scalars=np.array([float(p[1]) for p in points])))

    def _columns(self, rows: np.ndarray) -> Any:
        """Column getter for fields and derived signals (finite differences over t, the
        sums of :data:`LINEAR`, the limit lines of :data:`CONSTANTS`)."""
        col, prev = self._col, self._prev

        def get(name: str) -> np.ndarray:
            if name in LINEAR:
                return sum(w * rows[:, col[f]] for f, w in LINEAR[name])
            if name in CONSTANTS:
                key, sign = CONSTANTS[name]
                return np.full(len(rows), sign * self.limits[key])
            if name in self._running:
                return self._running[name](rows[:, col[RUNNING[name]]])
            if name not in DERIVED:
                return rows[:, col[name]]
            x, t = rows[:, col[DERIVED[name]]], rows[:, col["t"]]
            x0 = np.concatenate(([prev[col[DERIVED[name]]] if prev is not None else np.nan],
                                 x[:-1]))
            t0 = np.concatenate(([prev[col["t"]] if prev is not None else np.nan], t[:-1]))
            with np.errstate(divide="ignore", invalid="ignore"):
                v = (x - x0) / (t - t0)
            return np.where(np.isfinite(v), v, np.nan)

        return get


def limits_of(config: dict[str, Any]) -> dict[str, float]:
    """The lines a run's view draws, from its configuration (a ``Config.to_dict()``): the
    safety filter's force limit (N), the travel windows of the carts (m) and the tick period
    (µs)."""
    limits = {}
    safety = config.get("safety", {})
    for key in ("force_limit", "x1_min", "x1_max", "x2_min", "x2_max"):
        if key in safety:
            limits[key] = float(safety[key])
    if config.get("loop", {}).get("rate"):
        limits["period_us"] = 1e6 / float(config["loop"]["rate"])
    return limits


NO_DISPLAY = ("no display (DISPLAY and WAYLAND_DISPLAY unset), so no viewer can be spawned; "
              "save to a .rrd file or connect to a server instead")


def disable(sink: Any, why: str) -> None:
    """Turn a writer or sink off, saying why once (kept as its ``why``)."""
    sink.enabled = False
    sink.why = why
    log.warning("ecp210: Rerun sink disabled: %s", why)
