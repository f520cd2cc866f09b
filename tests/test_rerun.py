"""Rerun sink: layout, headless behaviour, and a live stream into a real headless server."""

from __future__ import annotations

import logging
import shutil
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from ecp210.control.controllers import COMMON_FIELDS, SLIDING_FIELDS
from ecp210.errors import ConfigError
from ecp210.rig.telemetry.blueprint import layout
from ecp210.rig.telemetry.handoff import TICK_BASE_FIELDS, Telemetry
from ecp210.rig.telemetry.rerun_sink import RerunSink

FIELDS = TICK_BASE_FIELDS + SLIDING_FIELDS


def rows_of(n: int) -> np.ndarray:
    rows = np.random.default_rng(3).normal(size=(n, len(FIELDS)))
    rows[:, 0] = np.arange(n)
    rows[:, 1] = np.arange(n) * 1e-3
    return rows


def scalar_rows(path: Path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(tick, values) of a multi-scalar entity in an .rrd file, in tick order."""
    from rerun.chunk import RrdReader

    ticks, values = [], []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != f"/{entity}" or chunk.is_static:
            continue
        rb = chunk.to_record_batch()
        ticks.append(np.asarray(rb.column("tick").to_numpy()))
        values.append(np.array(rb.column("Scalars:scalars").to_pylist()))
    tick = np.concatenate(ticks)
    order = np.argsort(tick, kind="stable")
    return tick[order], np.concatenate(values)[order]


def test_every_field_is_plotted_once() -> None:
    groups, phases = layout(FIELDS)
    plotted = [f for g in groups for f in g.fields]
    assert len(plotted) == len(set(plotted))
    assert set(FIELDS) - {"seq", "t", "fault", "warmup", "rig_t", "host_us"} <= set(plotted)
    assert {"rig_off", "host_off"} <= set(plotted)  # the clocks against the schedule
    assert {"v1_fd", "v2_fd"} <= set(plotted)  # velocity estimates to judge q̂2, q̂4 by
    assert {(p.x, p.y) for p in phases} == {("q1", "qhat2"), ("q3", "qhat4")}
    terms = next(g for g in groups if g.entity == "terms").fields
    assert set(terms) == {f for f in SLIDING_FIELDS if f.startswith("u_")}


def test_headless_spawn_disables_the_sink_once_and_the_run_goes_on(
        monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    for var in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    sink = RerunSink("spawn")
    with caplog.at_level(logging.WARNING, logger="ecp210.telemetry"), \
            Telemetry(FIELDS, [sink]) as tel:
        for r in rows_of(300).tolist():
            tel.push(tuple(r))
        tel.event(0.1, "fault", "test")
    stats = tel.close()
    assert not sink.enabled and sink.sent == 0
    assert stats.written == 300 and not stats.sink_errors
    assert len([r for r in caplog.records if "no display" in r.getMessage()]) == 1


@pytest.mark.parametrize("mode, addr", [("web", ""), ("save", "")])
def test_bad_modes_are_refused(mode: str, addr: str) -> None:
    with pytest.raises(ConfigError):
        RerunSink(mode, addr)


def test_save_sink_streams_every_tick_in_batches(tmp_path: Path) -> None:
    out = tmp_path / "live.rrd"
    rows = rows_of(1234)
    sink = RerunSink("save", str(out), batch=100)
    with Telemetry(FIELDS, [sink]) as tel:
        for r in rows.tolist():
            tel.push(tuple(r))
    tel.close()
    tick, values = scalar_rows(out, "position")
    assert np.array_equal(tick, np.arange(len(rows)))
    pos = next(g for g in layout(FIELDS)[0] if g.entity == "position")
    assert pos.unit == "mm" and pos.scale == 1e3
    assert np.array_equal(values[:, pos.fields.index("x2")], rows[:, FIELDS.index("x2")] * 1e3)


def _rerun_binary() -> str | None:
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / "rerun"
        if exe.exists():
            return str(exe)
    except ImportError:
        pass
    return shutil.which("rerun")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the server is still writing
@pytest.mark.skipif(_rerun_binary() is None, reason="no rerun binary")
def test_live_stream_into_a_headless_rerun_server(tmp_path: Path) -> None:
    port, out = _free_port(), tmp_path / "server.rrd"
    server = subprocess.Popen([str(_rerun_binary()), "--bind", "127.0.0.1", "--port", str(port),
                               "--save", str(out)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        for _ in range(300):  # wait until it listens
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.05)
        rows = rows_of(2500)
        fields = TICK_BASE_FIELDS + COMMON_FIELDS
        rows = rows[:, :len(fields)]
        sink = RerunSink("connect", f"rerun+http://127.0.0.1:{port}/proxy", batch=50)
        with Telemetry(fields, [sink]) as tel:
            for r in rows.tolist():
                tel.push(tuple(r))
            tel.event(1.0, "fault", "x1 above limit")
        assert tel.close().written == len(rows) and sink.sent == len(rows)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # the server writes what it received as it comes
            try:
                tick, values = scalar_rows(out, "position")
                if len(tick) == len(rows):
                    break
            except (OSError, ValueError, RuntimeError):
                pass
            time.sleep(0.2)
    finally:
        server.terminate()
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:  # what it received was read above; only its exit hung
            server.kill()
            server.wait()
    assert np.array_equal(tick, np.arange(len(rows)))
    x2 = next(g for g in layout(fields)[0] if g.entity == "position").fields.index("x2")
    assert np.array_equal(values[:, x2], rows[:, fields.index("x2")] * 1e3)  # in mm


@pytest.mark.skipif(_rerun_binary() is None, reason="no rerun binary")
@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_rerun_own_mcap_importer_decodes_the_protobuf_ticks(tmp_path: Path) -> None:
    """What ``rerun RUN.mcap`` shows: Rerun's importer turns ecp210.Tick into typed columns."""
    from rerun.chunk import RrdReader

    from ecp210.rig.config import Config
    from ecp210.rig.telemetry.mcap_sink import McapSink

    rows = rows_of(700)
    path, out = tmp_path / "run.mcap", tmp_path / "conv.rrd"
    with Telemetry(FIELDS, [McapSink(path, Config().to_dict(), {})]) as tel:
        for r in rows.tolist():
            tel.push((int(r[0]), *r[1:]))
    tel.close()
    subprocess.run([str(_rerun_binary()), "mcap", "convert", str(path), "-o", str(out)],
                   check=True, capture_output=True, timeout=120)
    decoded = [row for chunk in RrdReader(out).stream()
               if chunk.entity_path == "/ecp210/tick" and not chunk.is_static
               for rows_ in chunk.to_record_batch().column("ecp210.Tick:message").to_pylist()
               for row in rows_]
    assert len(decoded) == len(rows)
    decoded.sort(key=lambda d: d["seq"])
    assert [d["seq"] for d in decoded] == list(range(len(rows)))
    assert np.array_equal([d["x2"] for d in decoded], rows[:, FIELDS.index("x2")])
