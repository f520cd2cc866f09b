"""Marks on the live view's time axes (faults, overruns, live sets, profile segment edges), the
running p99 of the lateness and the overrun count, read back from the recordings written."""

from __future__ import annotations

import itertools
import threading
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from live_client import wait_for

import ecp210
from ecp210.control.controllers import SLIDING_FIELDS
from ecp210.rig.cli.main import main
from ecp210.rig.telemetry.blueprint import layout
from ecp210.rig.telemetry.handoff import TICK_BASE_FIELDS
from ecp210.rig.telemetry.marks import KINDS, STRIP, segment_edges
from ecp210.rig.telemetry.rerun_sink import RerunSink
from ecp210.rig.telemetry.running import Count, Trailing

pytest.importorskip("rerun")

FIELDS = TICK_BASE_FIELDS + SLIDING_FIELDS
LIMITS = {"force_limit": 10.0, "period_us": 1000.0, "x1_min": -0.04, "x1_max": 0.06,
          "x2_min": -0.04, "x2_max": 0.06}
LANE = {k.name: k.lane for k in KINDS}
CYCLE = 10
"""Rows of one drain of the telemetry hand-off in a real-time run (10 ms at 1 kHz)."""


def recorded(path: Path) -> dict[str, list[tuple[float, list[float]]]]:
    """entity -> (time s, scalars) of every temporal row of an .rrd, in time order (an
    empty list is the empty value that ends a mark's line)."""
    from rerun.chunk import RrdReader

    rows: dict[str, list[tuple[float, list[float]]]] = defaultdict(list)
    for chunk in RrdReader(path).stream():
        rb = chunk.to_record_batch()
        if chunk.is_static or "Scalars:scalars" not in rb.schema.names:
            continue
        times = [d.total_seconds() for d in rb.column("time").to_pylist()]
        rows[chunk.entity_path.lstrip("/")] += zip(times, rb.column("Scalars:scalars")
                                                   .to_pylist(), strict=True)
    return {e: sorted(r, key=lambda x: x[0]) for e, r in rows.items()}


def marks_of(rows: list[tuple[float, list[float]]]) -> list[tuple[float, float, float]]:
    """The vertical lines of a marks entity: (time, low end, high end), each checked to be two
    values and an empty one at one time."""
    assert len(rows) % 3 == 0
    lines = []
    for i in range(0, len(rows), 3):
        (t, a), (t1, b), (t2, end) = rows[i:i + 3]
        assert t == t1 == t2 and len(a) == len(b) == 1 and end == []
        lines.append((t, a[0], b[0]))
    return lines


def times(rec: dict[str, list[tuple[float, list[float]]]], entity: str) -> list[float]:
    return [round(t, 6) for t, _, _ in marks_of(rec.get(entity, []))]


def test_faults_sets_overruns_and_segment_edges_are_marked_at_their_times(
        tmp_path: Path) -> None:
    out = tmp_path / "live.rrd"
    n = 3000
    rows = np.zeros((n, len(FIELDS)))
    rows[:, 0] = np.arange(n)
    rows[:, 1] = t = np.arange(n) * 1e-3
    rows[:, FIELDS.index("x2")] = np.where(t >= 0.5, 0.02, 0.0)
    rows[:, FIELDS.index("late_us")] = np.arange(n) % 1000
    events = {800: ("set", '{"tick": 800, "set": {"beta": 2.0}}'),
              1200: ("overrun", "tick 1200"), 1500: ("overrun", "tick 1500"),
              1800: ("missed", "tick 1800"), 2100: ("overrun", "tick 2100"),
              2500: ("fault", "travel-x2: x2 outside the window; 0 N written"),
              2600: ("warning", "not a mark")}
    sink = RerunSink("save", str(out), batch=100, limits=LIMITS, edges=[0.5, 2.0])
    sink.open(FIELDS)
    for a in range(0, n, CYCLE):  # as the hand-off drains: a cycle's rows, then its events
        sink.write_ticks(rows[a:a + CYCLE])
        for i in range(a, a + CYCLE):
            if i in events:
                sink.write_event(rows[i, 1], *events[i], 0)
        sink.flush()
    sink.close()
    rec = recorded(out)
    want = {"fault": [2.5], "set": [0.8], "segment": [0.5, 2.0],
            "overrun": [1.2, 1.5, 1.8, 2.1]}
    for kind, at in want.items():
        lines = marks_of(rec[f"{STRIP}/{kind}"])
        assert [round(x[0], 6) for x in lines] == at, kind
        assert all((a, b) == pytest.approx((LANE[kind] + 0.1, LANE[kind] + 0.9))
                   for _, a, b in lines), kind
    for view in ("position", "tracking", "force", "late", "timing"):
        for kind in ("fault", "set", "segment"):
            assert times(rec, f"{view}/marks/{kind}") == want[kind], (view, kind)
    # overruns on the timing views only, each line over the view's whole fixed range
    assert times(rec, "late/marks/overrun") == want["overrun"]
    assert all((a, b) == (0.0, 1200.0) for _, a, b in marks_of(rec["late/marks/overrun"]))
    assert "position/marks/overrun" not in rec and "force/marks/overrun" not in rec
    # a line spans its view's data around it: the positions with the travel limits
    for _, a, b in marks_of(rec["position/marks/fault"]):
        assert a <= -40.0 and b >= 60.0
    # the running overrun count: 0 before the first, 3 (the overruns, not the missed ticks)
    # from the last on, never down
    count = [(t, v[0]) for t, v in rec["overruns"]]
    assert all(b >= a for (_, a), (_, b) in itertools.pairwise(count))
    assert max(v for t, v in count if t < 1.2) == 0 and count[-1][1] == 3
    assert all(v == 3 for t, v in count if t > 2.1) and count[-1][0] == pytest.approx(2.999)


def test_the_lateness_has_its_trailing_p99() -> None:
    x = np.arange(3000.0) % 1000
    tail = Trailing(n=1000, q=99, every=100)
    got = np.concatenate([tail(x[a:a + 250]) for a in range(0, 3000, 250)])
    assert np.isnan(got[:100]).all()
    for k in (100, 1000, 1700, 2900):
        assert got[k:k + 100] == pytest.approx(np.percentile(x[max(0, k - 1000):k], 99))


def test_the_count_steps_at_each_event_and_never_goes_back() -> None:
    c = Count(every=0.1)
    pts = c.at(0.0) + c.event(0.3) + c.at(0.35) + c.at(0.5) + c.event(0.4) + c.at(1.0)
    assert pts == [(0.0, 0), (0.3, 0), (0.3, 1), (0.5, 1), (0.5, 1), (0.5, 2), (1.0, 2)]


def column(rec: dict[str, list[tuple[float, list[float]]]], fields: tuple[str, ...],
           signal: str) -> np.ndarray:
    """The values of ``signal`` as its view plots them (in the view's unit)."""
    (group,) = [g for g in layout(fields, LIMITS)[0] if signal in g.fields]
    i = group.fields.index(signal)
    return np.array([v[i] for _, v in rec[group.entity]])


def check_views(rec: dict[str, list[tuple[float, list[float]]]], log: Any,
                cfg: ecp210.Config) -> None:
    """The limit lines at the configured values, the running p99 of the lateness and the
    overrun count (as many as the log's overrun events, at its end) of one recording."""
    fields = log.fields
    for signal, value in (("u_max", cfg.safety.force_limit), ("u_min", -cfg.safety.force_limit),
                          ("x2_hi", cfg.safety.x2_max * 1e3), ("x1_lo", cfg.safety.x1_min * 1e3),
                          ("period_us", 1e6 / cfg.loop.rate)):
        assert column(rec, fields, signal) == pytest.approx(value), signal
    late, p99 = column(rec, fields, "late_us"), column(rec, fields, "late_p99")
    assert np.isfinite(p99[100:]).all() and np.nanmax(p99) <= late.max()
    overruns = sum(e.kind == "overrun" for e in log.events)
    count = [v[0] for _, v in rec["overruns"]]
    assert count[-1] == overruns and rec["overruns"][-1][0] == pytest.approx(log.duration,
                                                                             abs=2e-3)


def test_a_profile_run_marks_its_segment_edges_live_and_in_replay(tmp_path: Path) -> None:
    log, live, replay = tmp_path / "run.mcap", tmp_path / "live.rrd", tmp_path / "replay.rrd"
    assert main(["run", "--reference", "0.01@0.4,minjerk:0.02@0.4,hold@0.4", "--duration",
                 "1.5", "--out", str(log), "--rerun-save", str(live), "-q"]) == 0
    assert main(["replay", str(log), "--save", str(replay)]) == 0
    edges = [0.0, 0.4, 0.8, 1.2]
    run = ecp210.read_log(log)
    assert segment_edges(run.meta["reference"]) == pytest.approx(edges)
    for path in (live, replay):
        rec = recorded(path)
        assert times(rec, f"{STRIP}/segment") == edges, path.name
        assert times(rec, "position/marks/segment") == edges, path.name
        assert times(rec, f"{STRIP}/fault") == [], path.name
        check_views(rec, run, ecp210.load_config("paper"))


@pytest.mark.slow  # a real-time run with a live set; the marks' times are the fast tests above
@pytest.mark.realtime
def test_a_live_set_and_the_fault_it_causes_are_marked_live_and_in_replay(
        tmp_path: Path) -> None:
    sock, out = str(tmp_path / "c.sock"), tmp_path / "run.mcap"
    live, replay = tmp_path / "live.rrd", tmp_path / "replay.rrd"
    cfg = ecp210.load_config("paper").with_overrides(
        driver={"watchdog": 0.5}, loop={"max_missed": 1000, "clock": "realtime"},
        safety={"stale_ticks": 1000}, reference={"profile": "0.01@1,minjerk:0.02@0.5,hold@1"},
        log={"rerun": "save", "rerun_addr": str(live)})

    def client() -> None:
        with wait_for(sock, 300) as rig:
            rig.set({"controller.beta": 0.5})
        with wait_for(sock, 450) as rig:  # the carts at rest: the profile's ramp at 1 s trips it
            rig.set({"safety.v_limit": 0.03})

    th = threading.Thread(target=client)
    th.start()
    result = ecp210.run(cfg, control=sock, out=out, duration=2.5)
    th.join(10)
    assert result.exit_code == 1 and "velocity" in result.message
    assert main(["replay", str(out), "--save", str(replay)]) == 0
    log = ecp210.read_log(out)
    sets = [round(e.t, 6) for e in log.events if e.kind == "set"]
    (fault,) = [round(e.t, 6) for e in log.events if e.kind == "fault"]
    assert len(sets) == 2 and sets[1] < fault and 1.0 < fault < 1.5
    for path in (live, replay):
        rec = recorded(path)
        for view in (STRIP, "position/marks", "force/marks", "late/marks"):
            assert times(rec, f"{view}/set") == sets, (path.name, view)
            assert times(rec, f"{view}/fault") == [fault], (path.name, view)
            # the edges the run reached: not the profile's 1.5 s and 2.5 s
            assert times(rec, f"{view}/segment") == [0.0, 1.0], (path.name, view)
        overruns = [round(e.t, 6) for e in log.events if e.kind in ("overrun", "missed")]
        assert times(rec, f"{STRIP}/overrun") == overruns, path.name
        check_views(rec, log, cfg)
