"""What the Rerun viewer shows of a run: entities by group and the blueprint laying them out.

Live (``RerunSink``) and replayed (``ecp210 replay``) runs use the same :func:`layout` and
:func:`blueprint`, so a log from the rig and one from SIL look the same. Each group of tick
fields is one entity holding a multi-scalar series in one unit (one ``send_columns`` per group
and batch, design.md, Telemetry); the phase portraits are 2D points; events are a text log.

The layout is made for people watching a 1 kHz run: the positions x2 vs x2d and x1 vs x1d are
the large main view with the tracking error beside it, every other quantity has a plot of its
own unit (s of (14) apart from N(s) of (16), u∞ of (42) in m/s²), the positions have the
travel limits as lines, the force its ±limit and the lateness the period budget, its trailing
p99 and, beside it, the overrun count (:data:`COUNT`). Faults, overruns, live sets and the
profile's segment edges are marked on the time axes and in a strip of their own
(:mod:`~.marks`). Every view follows the playhead on the one timeline the viewer opens on
(``time``) and shows the last :data:`WINDOW` seconds; the colours are fixed and the legends off
(each title names its lines and their colours).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, NamedTuple

if TYPE_CHECKING:
    import rerun.blueprint as rrb

EVENTS = "events"
"""Entity of the text log (faults, overruns, start/stop, sets, dropped records)."""

TIMELINE = "time"
"""The timeline the viewer opens on (duration = the tick's scheduled t); ``tick`` is the other."""

WINDOW = 8.0
"""Seconds of the past every view shows behind the playhead (live: a scrolling window)."""


class Group(NamedTuple):
    """One time-series entity: a title, its unit, the tick fields (or derived signals) it plots
    and the factor from their SI unit to ``unit`` (1e3: m -> mm)."""

    entity: str
    title: str
    unit: str
    fields: tuple[str, ...]
    scale: float = 1.0
    cap: tuple[float, float] | None = None
    """A fixed y range (in ``unit``) where rare spikes would hide the rest; else auto."""


class Phase(NamedTuple):
    """One phase portrait: a 2D point (x field, y field) per tick, each scaled to its unit."""

    entity: str
    title: str
    x: str
    y: str
    x_scale: float
    y_scale: float


GROUPS: tuple[Group, ...] = (
    Group("position", "positions: x2 (blue) vs x2d (light blue), x1 (orange) vs x1d (yellow), "
          "travel limits (red)", "mm", ("x2", "x2d", "x1", "x1d", "x2_lo", "x2_hi", "x1_lo",
                                        "x1_hi"), 1e3),
    Group("tracking", "tracking error x2−x2d (blue), x1−x1d (orange)", "mm",
          ("e2", "e1"), 1e3),
    Group("force", "force u (blue), u_cmd (orange), ±limit (red)",
          "N", ("u", "u_cmd", "u_max", "u_min")),
    Group("error", "errors (8) q3, q̂3 (blues), q1, q̂1 (oranges)",
          "mm", ("q3", "qhat3", "q1", "qhat1"), 1e3),
    Group("velocity", "velocities q̂4, q4, Δx2/Δt; q̂2, q2, Δx1/Δt", "m/s",
          ("qhat4", "q4", "v2_fd", "qhat2", "q2", "v1_fd")),
    Group("surface", "sliding surface s of (14)", "m/s", ("s",)),
    Group("reaching", "reaching law N(s) of (16)", "1", ("n_s",)),
    Group("uinf", "H∞ term u∞ of (42)", "m/s²", ("uinf",)),
    Group("late", "lateness (blue), p99 of the last 1000 ticks (light blue), period (red)", "µs",
          ("late_us", "late_p99", "period_us"), 1.0, (0.0, 1200.0)),
    Group("timing", "read, compute, write, push (≤100)", "µs",
          ("read_us", "compute_us", "write_us", "push_us"), 1.0, (0.0, 100.0)),
    Group("clock", "rig_t − t (blue), host − t (orange)", "ms",
          ("rig_off", "host_off"), 1e3),
)
"""Fixed groups; a field absent from a run is left out of its group."""

DERIVED = {"v1_fd": "x1", "v2_fd": "x2"}
"""Derived signals: backward difference of a position over t (a velocity estimate)."""

RUNNING = {"late_p99": "late_us"}
"""Derived signals: the trailing p99 of a timing (:class:`~.running.Trailing`)."""

LINEAR: dict[str, tuple[tuple[str, float], tuple[str, float]]] = {
    "e2": (("x2", 1.0), ("x2d", -1.0)),
    "e1": (("x1", 1.0), ("x1d", -1.0)),
    "rig_off": (("rig_t", 1.0), ("t", -1.0)),
    "host_off": (("host_us", 1e-6), ("t", -1.0)),
}
"""Derived signals: a weighted sum of two fields, in SI units."""

CONSTANTS: dict[str, tuple[str, float]] = {
    "u_max": ("force_limit", 1.0),
    "u_min": ("force_limit", -1.0),
    "period_us": ("period_us", 1.0),
    "x2_lo": ("x2_min", 1.0), "x2_hi": ("x2_max", 1.0),
    "x1_lo": ("x1_min", 1.0), "x1_hi": ("x1_max", 1.0),
}
"""Lines drawn at a limit: signal -> (key of the run's limits, sign)."""

COLORS: dict[str, tuple[int, int, int]] = {
    "x2": (31, 119, 230), "x2d": (140, 190, 255), "x1": (240, 130, 20), "x1d": (240, 210, 60),
    "e2": (31, 119, 230), "e1": (240, 130, 20),
    "u": (31, 119, 230), "u_cmd": (240, 130, 20), "u_max": (220, 40, 40), "u_min": (220, 40, 40),
    "q3": (31, 119, 230), "qhat3": (140, 190, 255), "q1": (240, 130, 20), "qhat1": (240, 210, 60),
    "qhat4": (31, 119, 230), "q4": (140, 190, 255), "v2_fd": (120, 120, 200),
    "qhat2": (240, 130, 20), "q2": (240, 210, 60), "v1_fd": (200, 150, 100),
    "s": (40, 180, 120), "n_s": (180, 90, 200), "uinf": (200, 60, 140),
    "x2_lo": (220, 40, 40), "x2_hi": (220, 40, 40), "x1_lo": (160, 30, 30), "x1_hi": (160, 30, 30),
    "late_us": (31, 119, 230), "late_p99": (140, 190, 255), "period_us": (220, 40, 40),
    "read_us": (31, 119, 230), "compute_us": (240, 130, 20), "write_us": (40, 180, 120),
    "push_us": (180, 90, 200), "overruns": (255, 200, 0), "rig_off": (31, 119, 230),
    "host_off": (240, 130, 20),
}
"""Fixed colour of each signal (pairs x vs xd: dark vs light of one hue; limits red)."""

PALETTE: tuple[tuple[int, int, int], ...] = (
    (31, 119, 230), (240, 130, 20), (40, 180, 120), (180, 90, 200), (220, 40, 40),
    (240, 210, 60), (0, 190, 200), (200, 60, 140))
"""Colours of the signals :data:`COLORS` does not name (the controller's terms, others), in
the order of their plot."""


def color_of(field: str, index: int) -> tuple[int, int, int]:
    """The colour of signal ``field``, the ``index``-th line of its plot."""
    return COLORS.get(field, PALETTE[index % len(PALETTE)])


COUNT = Group("overruns", "overruns so far", "1", ("overruns",))
"""The running count of overruns (:class:`~.running.Count` of the overrun events), a plot of
its own beside the timings in a run with them (:func:`counts_overruns`)."""


def counts_overruns(fields: Sequence[str]) -> bool:
    """Whether a run with these tick fields gets the plot :data:`COUNT` (it has tick timings)."""
    return "late_us" in fields


PHASES: tuple[Phase, ...] = (
    Phase("phase/cart2", "phase portrait q3 (mm, right) vs q̂4 (cm/s, down)", "q3", "qhat4",
          1e3, 1e2),
    Phase("phase/cart1", "phase portrait q1 (mm, right) vs q̂2 (cm/s, down)", "q1", "qhat2",
          1e3, 1e2),
)

_UNPLOTTED = ("seq", "t", "fault", "warmup")
"""Fields no plot shows: the indexes, and the flags (faults and warm-up are events)."""


def have_signals(fields: Sequence[str], limits: Mapping[str, float] = ()) -> set[str]:
    """The fields and the derived signals and limit lines a run with these fields can plot."""
    have = set(fields) | {d for d, src in DERIVED.items() if src in fields and "t" in fields}
    have |= {d for d, src in RUNNING.items() if src in fields}
    have |= {d for d, terms in LINEAR.items() if all(f in fields for f, _ in terms)}
    return have | {c for c, (key, _) in CONSTANTS.items() if key in limits}


def layout(fields: Sequence[str], limits: Mapping[str, float] = ()) -> tuple[
        list[Group], list[Phase]]:
    """The groups and phase portraits for a run with these tick fields (and ``limits``:
    ``force_limit`` in N, ``period_us``, the travel windows ``x1_min`` ... in m); every field
    not in a fixed group goes to ``terms`` (the controller's terms of u, N) or to a plot of its
    own unit."""
    from ecp210.rig.telemetry.units import unit_of

    have = have_signals(fields, limits)
    groups = [g._replace(fields=tuple(f for f in g.fields if f in have)) for g in GROUPS]
    groups = [g for g in groups if g.fields and not set(g.fields) <= set(CONSTANTS)]
    placed = {f for g in groups for f in g.fields} | set(_UNPLOTTED)
    placed |= {f for d in placed & set(LINEAR) for f, _ in LINEAR[d]}  # rig_t, host_us
    rest = [f for f in fields if f not in placed]
    terms = tuple(f for f in rest if f.startswith("u_"))
    if terms:
        groups.insert(3, Group("terms", "terms of the control law", "N", terms))
    for f in (f for f in rest if not f.startswith("u_")):
        groups.append(Group(f"other/{f}", f, unit_of(f) or "1", (f,)))
    phases = [p for p in PHASES if p.x in have and p.y in have]
    return groups, phases


def blueprint(fields: Sequence[str], limits: Mapping[str, float] = ()) -> rrb.Blueprint:
    """The positions as the large main view with the tracking error and the force beside it,
    the strip of marks under them, the other plots in a grid below, phase portraits at the side
    and the events as a wide text log at the bottom; the time panel collapsed to its play bar
    (the plots get its height: at 1600×1000 each plot of the grid is readable); the viewer opens
    on :data:`TIMELINE`
    (Rerun is imported here, not with the module: the loop's process never loads it)."""
    import rerun.blueprint as rrb

    from ecp210.rig.telemetry.marks import KINDS, STRIP, strip_title

    groups, phases = layout(fields, limits)
    window = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.cursor_relative(
        seconds=-WINDOW), end=rrb.TimeRangeBoundary.cursor_relative())

    def series(g: Group) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(
            origin=g.entity, name=f"{g.title} ({g.unit})", time_ranges=window,
            plot_legend=rrb.PlotLegend(visible=False),
            axis_y=rrb.ScalarAxis(range=g.cap) if g.cap else None)

    shown = list(groups)
    if counts_overruns(fields):  # after the timings
        shown.insert(max((i + 1 for i, g in enumerate(shown) if g.entity in ("late", "timing")),
                         default=len(shown)), COUNT)
    views = {g.entity: series(g) for g in shown}
    main = [views.pop(e) for e in ("position",) if e in views]
    beside = [views.pop(e) for e in ("tracking", "force") if e in views]
    portraits = [rrb.Spatial2DView(origin=p.entity, name=p.title, time_ranges=window,
                                   rulers=True) for p in phases]
    top = rrb.Horizontal(*main, rrb.Vertical(*beside), column_shares=[2, 1]) if beside else main[0]
    body = rrb.Grid(*views.values(), grid_columns=4)
    strip = rrb.TimeSeriesView(origin=STRIP, name=strip_title(), time_ranges=window,
                               plot_legend=rrb.PlotLegend(visible=False),
                               axis_y=rrb.ScalarAxis(range=(0.0, float(len(KINDS)))))
    left = rrb.Vertical(top, strip, body, row_shares=[3, 0.5, 2.6])
    side = rrb.Vertical(*portraits) if portraits else None
    upper = rrb.Horizontal(left, side, column_shares=[4, 1]) if side else left
    events = rrb.TextLogView(origin=EVENTS, name="events", columns=rrb.TextLogColumns(
        timeline_columns=[rrb.encodings.TimelineColumn(TIMELINE)],
        text_log_columns=[rrb.encodings.TextLogColumn(k) for k in ("LogLevel", "Body")]))
    return rrb.Blueprint(
        rrb.Vertical(upper, events, row_shares=[6, 1]),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed"),
        collapse_panels=True,
    )
