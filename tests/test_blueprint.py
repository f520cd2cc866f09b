"""The live view's blueprint, read back from the blueprint itself: every view follows the
playhead with the same window on the timeline the viewer opens on, and names its unit."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from ecp210.control.controllers import SLIDING_FIELDS
from ecp210.rig.telemetry.blueprint import WINDOW, blueprint, layout
from ecp210.rig.telemetry.handoff import TICK_BASE_FIELDS
from ecp210.rig.telemetry.marks import KINDS, STRIP
from ecp210.rig.telemetry.units import unit_of

rrb = pytest.importorskip("rerun.blueprint")

FIELDS = TICK_BASE_FIELDS + SLIDING_FIELDS
LIMITS = {"force_limit": 10.0, "period_us": 1000.0, "x1_min": -0.04, "x1_max": 0.06,
          "x2_min": -0.04, "x2_max": 0.06}
DERIVED_SI = {"e1": "m", "e2": "m", "v1_fd": "m/s", "v2_fd": "m/s", "rig_off": "s",
              "host_off": "s", "u_max": "N", "u_min": "N", "period_us": "µs",
              "late_p99": "µs", "x1_lo": "m", "x1_hi": "m", "x2_lo": "m", "x2_hi": "m"}
"""SI unit of each derived signal (what it is, stated here, not taken from the code)."""
SHOWN = {("m", 1e3): "mm", ("s", 1e3): "ms", ("m/s^2", 1.0): "m/s²"}
"""The unit a plot shows for an SI unit and a scale (else the SI unit itself, scale 1)."""


def views(container: Any) -> Iterator[Any]:
    if isinstance(container, rrb.View):
        yield container
        return
    for part in container.contents:
        yield from views(part)


def ranges(view: Any) -> list[dict[str, Any]]:
    r = view.properties.get("VisibleTimeRanges")
    return r.ranges.as_arrow_array().to_pylist() if r is not None else []


def test_the_viewer_opens_on_the_timeline_every_view_follows_with_a_window() -> None:
    bp = blueprint(FIELDS, LIMITS)
    timeline = bp.time_panel.timeline
    window = {"timeline": timeline, "range": {"start": -round(WINDOW * 1e9), "end": 0}}
    shown = [v for v in views(bp.root_container) if not isinstance(v, rrb.TextLogView)]
    assert timeline == "time" and 3 <= WINDOW <= 20
    # every group, both portraits, the overrun count and the event strip
    assert len(shown) == len(layout(FIELDS, LIMITS)[0]) + 4
    for v in shown:
        assert ranges(v) == [window], v.name


def test_every_plot_has_one_unit_named_in_its_title() -> None:
    groups, _ = layout(FIELDS, LIMITS)
    names = {v.origin: v.name for v in views(blueprint(FIELDS, LIMITS).root_container)}
    for g in groups:
        si = {DERIVED_SI.get(f) or unit_of(f) for f in g.fields}
        assert len(si) == 1, (g.entity, si)  # one quantity per axis
        (unit,) = si
        want = SHOWN.get((unit, g.scale), unit if g.scale == 1.0 else None)
        assert want is not None and names[g.entity].endswith(f"({want})"), names[g.entity]
    by_entity = {g.entity: g for g in groups}
    assert names["uinf"].endswith("(m/s²)") and by_entity["surface"].fields == ("s",)
    assert by_entity["reaching"].fields == ("n_s",)
    assert by_entity["position"].fields[:4] == ("x2", "x2d", "x1", "x1d")
    assert {"x2_lo", "x2_hi", "x1_lo", "x1_hi"} <= set(by_entity["position"].fields)
    assert {"u_max", "u_min"} <= set(by_entity["force"].fields)
    assert by_entity["late"].fields == ("late_us", "late_p99", "period_us")
    assert names["overruns"].endswith("(1)")
    assert "late_us" not in by_entity["timing"].fields and by_entity["timing"].cap


def test_legends_are_off_and_the_position_view_has_the_largest_share() -> None:
    bp = blueprint(FIELDS, LIMITS)
    series = [v for v in views(bp.root_container) if isinstance(v, rrb.TimeSeriesView)]
    for v in series:
        legend = v.properties["PlotLegend"].visible.as_arrow_array().to_pylist()
        assert legend == [False], v.name
    left = bp.root_container.contents[0].contents[0]  # events below, portraits beside
    assert left.row_shares[0] > left.row_shares[1]  # the main row above the grid of plots
    main = left.contents[0]
    assert main.column_shares[0] > main.column_shares[1]  # positions, then error and force
    assert main.contents[0].origin == "position"


def test_the_event_strip_lies_under_the_main_row_with_a_lane_per_kind_of_mark() -> None:
    bp = blueprint(FIELDS, LIMITS)
    left = bp.root_container.contents[0].contents[0]
    strip = left.contents[1]
    assert isinstance(strip, rrb.TimeSeriesView) and strip.origin == STRIP
    assert left.row_shares[1] < left.row_shares[2] < left.row_shares[0]  # a strip, not a plot
    axis = strip.properties["ScalarAxis"].range.as_arrow_array().to_pylist()
    assert axis == [[0.0, float(len(KINDS))]]
    assert sorted(k.lane for k in KINDS) == list(range(len(KINDS)))
    for k in KINDS:
        assert k.label in strip.name
    # every time-series view shows the entities below its origin: the marks <view>/marks/<kind>
    for v in views(bp.root_container):
        if isinstance(v, rrb.TimeSeriesView):
            assert v.contents == "$origin/**", v.name


def test_the_overrun_count_has_a_plot_of_its_own_after_the_timings() -> None:
    grid = blueprint(FIELDS, LIMITS).root_container.contents[0].contents[0].contents[2]
    origins = [v.origin for v in views(grid)]
    assert origins.index("overruns") == origins.index("timing") + 1, origins
    assert isinstance(grid, rrb.Grid)
    no_timings = tuple(f for f in FIELDS if not f.endswith("_us"))
    assert "overruns" not in [v.origin for v in views(blueprint(no_timings).root_container)]
