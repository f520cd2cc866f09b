"""``ecp210 replay`` and ``ecp210 log info`` on logs written by the telemetry and by the loop."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ecp210.control.controllers import SLIDING_FIELDS
from ecp210.rig.cli.main import main
from ecp210.rig.config import Config
from ecp210.rig.telemetry.blueprint import COUNT, layout
from ecp210.rig.telemetry.handoff import TICK_BASE_FIELDS, Telemetry
from ecp210.rig.telemetry.marks import strip_title
from ecp210.rig.telemetry.mcap_sink import McapSink
from ecp210.rig.telemetry.reader import TruncatedLogWarning, read_log

FIELDS = TICK_BASE_FIELDS + SLIDING_FIELDS


def synthetic_log(path: Path, n: int, *, capacity: int | None = None,
                  edit: Any = None) -> np.ndarray:
    """A log of ``n`` pushed ticks (values from a seeded generator); returns the rows pushed.
    With ``capacity`` < n and the telemetry not started, the surplus is dropped."""
    rows = np.random.default_rng(5).normal(size=(n, len(FIELDS)))
    rows[:, 0] = np.arange(n)
    rows[:, 1] = np.arange(n) * 1e-3
    rows[:, FIELDS.index("fault")] = 0.0
    rows[:, FIELDS.index("late_us")] = 3.0
    if edit is not None:
        rows = edit(rows)
    tel = Telemetry(FIELDS, [McapSink(path, Config().to_dict(), {"driver_url": "sim://"})],
                    capacity=capacity or n)
    if capacity is None:
        tel.start()
    for r in rows.tolist():
        tel.push((int(r[0]), *r[1:]))
    tel.event(float(rows[n // 2, 1]), "fault", "travel limit x2")
    tel.close()
    return rows


def rrd_content(path: Path) -> tuple[dict[str, list[Any]], list[str], list[str]]:
    """(entity -> record batches of the recording, view names of the blueprint, log texts)."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    entities: dict[str, list[Any]] = {}
    texts: list[str] = []
    for chunk in reader.stream():
        if chunk.is_static:
            continue
        rb = chunk.to_record_batch()
        entities.setdefault(chunk.entity_path.lstrip("/"), []).append(rb)
        if "TextLog:text" in rb.schema.names:
            texts += [t for row in rb.column("TextLog:text").to_pylist() for t in row]
    views = []
    for chunk in reader.stream(store=reader.blueprints()[0]):
        rb = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in rb.schema.names:
            views += [v for row in rb.column("ViewBlueprint:display_name").to_pylist()
                      for v in row]
    return entities, views, texts


def column(batches: list[Any], k: int) -> tuple[np.ndarray, np.ndarray]:
    tick = np.concatenate([rb.column("tick").to_numpy() for rb in batches])
    vals = np.concatenate([np.array(rb.column("Scalars:scalars").to_pylist())[:, k]
                           for rb in batches])
    order = np.argsort(tick, kind="stable")
    return tick[order], vals[order]


def test_replay_save_writes_every_tick_with_the_blueprint(tmp_path: Path, capsys: Any) -> None:
    log_path, out = tmp_path / "run.mcap", tmp_path / "out.rrd"
    rows = synthetic_log(log_path, 5000)
    assert main(["replay", str(log_path), "--save", str(out)]) == 0
    assert "replayed 5000 ticks" in capsys.readouterr().out
    entities, views, texts = rrd_content(out)
    groups, phases = layout(FIELDS)
    pos = next(g for g in groups if g.entity == "position")
    tick, x2 = column(entities["position"], pos.fields.index("x2"))
    log = read_log(log_path)
    assert np.array_equal(tick, log.ticks["seq"])
    assert pos.unit == "mm"
    assert np.array_equal(x2, log.ticks["x2"] * 1e3) and np.array_equal(x2, rows[:, 3] * 1e3)
    assert {g.entity for g in groups} | {p.entity for p in phases} <= set(entities)
    assert set(views) == ({f"{g.title} ({g.unit})" for g in [*groups, COUNT]}
                          | {p.title for p in phases} | {strip_title(), "events"})
    assert any("travel limit x2" in t for t in texts)


def test_replay_of_a_truncated_log_sends_what_was_recovered(tmp_path: Path,
                                                            capsys: Any) -> None:
    log_path, cut, out = tmp_path / "run.mcap", tmp_path / "cut.mcap", tmp_path / "cut.rrd"
    synthetic_log(log_path, 20_000)
    data = log_path.read_bytes()
    cut.write_bytes(data[:len(data) // 2])
    with pytest.warns(TruncatedLogWarning):
        k = len(read_log(cut))
    assert 0 < k < 20_000
    assert main(["replay", str(cut), "--save", str(out)]) == 0
    assert "truncated" in capsys.readouterr().err
    entities, _, _ = rrd_content(out)
    tick, _ = column(entities["position"], 0)
    assert np.array_equal(tick, np.arange(k))


def test_log_info_counts_gaps_faults_overruns_and_drops(tmp_path: Path, capsys: Any) -> None:
    def edit(rows: np.ndarray) -> np.ndarray:
        rows = np.delete(rows, np.s_[100:110], axis=0)  # 10 ticks never logged
        rows[2000:, FIELDS.index("fault")] = 1.0
        rows[[50, 60, 70], FIELDS.index("late_us")] = 1500.0  # more than one 1 ms period
        return rows

    log_path = tmp_path / "run.mcap"
    rows = synthetic_log(log_path, 4000, capacity=3000, edit=edit)  # 990 pushes dropped
    assert main(["log", "info", str(log_path)]) == 0
    out = capsys.readouterr().out
    assert "ticks:       3000, seq 0..3009" in out
    assert "seq gaps:    1 (10 ticks missing" in out
    assert "faults:      1000 ticks with fault set, first at t = 2.010 s, 1 fault events" in out
    assert "overruns:    3 ticks later than one period" in out
    assert f"dropped:     {len(rows) - 3000} tick records" in out
    assert "controller smc-hinf" in out
