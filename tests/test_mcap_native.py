"""The MCAP log as generic tools see it: ``rerun mcap check``, Metadata records, units in the
channel metadata, events as ``foxglove.Log``, publish_time, the header; old logs still read."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from google.protobuf import descriptor_pb2
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory

from ecp210.rig.config import Config
from ecp210.rig.telemetry.handoff import TICK_BASE_FIELDS, Telemetry
from ecp210.rig.telemetry.mcap_sink import EVENT_TOPIC, TICK_TOPIC, McapSink
from ecp210.rig.telemetry.proto import (
    CONFIG_TYPE,
    TICK_TYPE,
    TickCodec,
    config_schema,
    message_class,
    tick_schema,
)
from ecp210.rig.telemetry.reader import read_log

pytestmark = pytest.mark.xdist_group("test_mcap_native")
"""The module's fixtures are built once: its tests run on one worker (pytest-xdist)."""

FIELDS = (*TICK_BASE_FIELDS, "x1d", "x2d", "u_lam")
EPOCH = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def fresh(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A log of a 1 s lockstep run of the shipped configuration, written by ``ecp210 run``."""
    path = tmp_path_factory.mktemp("native") / "run.mcap"
    subprocess.run([sys.executable, "-m", "ecp210", "run", "--duration", "1", "--out",
                    str(path)], check=True, capture_output=True, timeout=300)
    return path


def test_rerun_mcap_check_finds_no_problem(fresh: Path) -> None:
    res = subprocess.run([sys.executable, "-m", "rerun", "mcap", "check", "--full", str(fresh)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "PROBLEM" not in res.stdout and "conflict" not in res.stdout, res.stdout
    rows = {line.split()[-2]: line.split()[0] for line in res.stdout.splitlines()
            if "/ecp210/" in line}
    assert rows == {"/ecp210/config": "ok", "/ecp210/tick": "ok", "/ecp210/event": "ok"}


def test_publish_time_is_log_time_and_never_goes_back(fresh: Path) -> None:
    with open(fresh, "rb") as f:
        messages = [(ch.topic, m.log_time, m.publish_time)
                    for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]
    assert {topic for topic, _, _ in messages} == {"/ecp210/config", TICK_TOPIC, EVENT_TOPIC}
    for topic in {topic for topic, _, _ in messages}:
        log_t = np.array([lt for tp, lt, _ in messages if tp == topic])
        pub_t = np.array([pt for tp, _, pt in messages if tp == topic])
        assert np.all(pub_t <= log_t), topic
        assert np.all(np.diff(pub_t) >= 0) and np.all(np.diff(log_t) >= 0), topic
    ticks = [lt for tp, lt, _ in messages if tp == TICK_TOPIC]
    assert len(ticks) == 1000 and np.all(np.diff(ticks) == 1_000_000)  # 1 kHz grid, in ns


def test_config_and_run_info_are_metadata_records(fresh: Path) -> None:
    log = read_log(fresh)
    with open(fresh, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        records = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.library.startswith("ecp210 ")
    assert set(records) == {"config", "run"}
    nested: dict = {}  # "section.sub.key" -> JSON value, rebuilt into the nested config
    for key, value in records["config"].items():
        *path, last = key.split(".")
        node = nested
        for part in path:
            node = node.setdefault(part, {})
        node[last] = json.loads(value)
    assert nested == log.config and nested["loop"]["rate"] == 1000.0
    run = records["run"]
    assert run["driver_url"] == "sim://"
    assert int(run["epoch_ns"]) == log.meta["epoch_ns"]
    assert json.loads(run["tick_fields"]) == list(log.fields)


def test_every_tick_field_has_its_unit_in_the_channel_metadata(fresh: Path) -> None:
    with open(fresh, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    tick = next(c for c in summary.channels.values() if c.topic == TICK_TOPIC)
    units = {k.removeprefix("unit."): v for k, v in tick.metadata.items()}
    assert list(units) == list(read_log(fresh).fields)
    assert units["t"] == "s" and units["late_us"] == "µs" and units["compute_us"] == "µs"
    assert {units[f] for f in ("x1", "x2", "x1d", "x2d", "q1", "q3")} == {"m"}
    assert {units[f] for f in ("u", "u_cmd", "u_lam", "u_visc", "u_hinf")} == {"N"}
    assert units["q2"] == units["qhat4"] == "m/s"


def _write(path: Path, events: tuple[tuple[float, str, str], ...]) -> None:
    rows = np.zeros((200, len(FIELDS)))
    rows[:, 0] = np.arange(200)
    rows[:, 1] = np.arange(200) * 1e-3
    with Telemetry(FIELDS, [McapSink(path, Config().to_dict(), {"epoch_ns": EPOCH})]) as tel:
        for r in rows.tolist():
            tel.push((int(r[0]), *r[1:]))
        for ev in events:
            tel.event(*ev)


def test_events_decode_as_foxglove_log_with_their_level_and_time(tmp_path: Path) -> None:
    path = tmp_path / "events.mcap"
    events = ((0.15, "fault", "x1 above 0.06 m"), (0.05, "warning", "late start"),
              (0.1, "start", "sim://"))
    _write(path, events)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        logged = [(schema.name, m.log_time, m.publish_time, msg)
                  for schema, ch, m, msg in reader.iter_decoded_messages(log_time_order=False)
                  if ch.topic == EVENT_TOPIC]
    assert {name for name, _, _, _ in logged} == {"foxglove.Log"}
    by_text = {msg.message: msg for _, _, _, msg in logged}
    for t, kind, text in events:
        msg = by_text[text]
        assert msg.name == kind
        assert msg.timestamp.ToNanoseconds() == EPOCH + round(t * 1e9)  # its own time
    assert type(by_text["x1 above 0.06 m"]).Level.Name(by_text["x1 above 0.06 m"].level) == (
        "ERROR")
    assert by_text["late start"].level == type(by_text["late start"]).Level.Value("WARNING")
    assert by_text["sim://"].level == type(by_text["sim://"]).Level.Value("INFO")
    log_t = [lt for _, lt, _, _ in logged]
    assert log_t == sorted(log_t)  # raised out of order, logged in order
    assert all(pt == lt for _, lt, pt, _ in logged)
    got = {(e.kind, e.text): e.t for e in read_log(path).events}
    for t, kind, text in events:
        assert got[kind, text] == pytest.approx(t, abs=1e-9)


def test_a_log_with_the_earlier_event_message_still_reads(tmp_path: Path) -> None:
    """Logs written before the events moved to foxglove.Log: ``ecp210.Event`` (t, kind, text)
    and the wall clock as the event's publish_time."""
    fd = descriptor_pb2.FileDescriptorProto(name="ecp210/event.proto", package="ecp210",
                                            syntax="proto3")
    msg = fd.message_type.add(name="Event")
    F = descriptor_pb2.FieldDescriptorProto
    for number, (name, type_) in enumerate((("t", F.TYPE_DOUBLE), ("kind", F.TYPE_STRING),
                                            ("text", F.TYPE_STRING)), start=1):
        msg.field.add(name=name, number=number, type=type_, label=F.LABEL_OPTIONAL)
    event_schema = descriptor_pb2.FileDescriptorSet(file=[fd]).SerializeToString()
    fields = ("seq", "t", "x1")
    rows = np.column_stack([np.arange(5), np.arange(5) * 1e-3, np.linspace(0, 1e-3, 5)])
    path = tmp_path / "old.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="python mcap")
        ids = {}
        for topic, name, data in (("/ecp210/config", CONFIG_TYPE, config_schema()),
                                  (TICK_TOPIC, TICK_TYPE, tick_schema(fields)),
                                  (EVENT_TOPIC, "ecp210.Event", event_schema)):
            sid = w.register_schema(name=name, encoding="protobuf", data=data)
            ids[topic] = w.register_channel(topic=topic, message_encoding="protobuf",
                                            schema_id=sid)
        cfg = message_class(config_schema(), CONFIG_TYPE)(
            config_json=json.dumps({"loop": {"rate": 1000.0}}), epoch_ns=EPOCH,
            meta_json=json.dumps({"epoch_ns": EPOCH, "driver_url": "sim://"}))
        w.add_message(ids["/ecp210/config"], EPOCH, cfg.SerializeToString(), EPOCH + 7)
        for r, data in zip(rows, TickCodec(fields).encode(rows), strict=True):
            lt = EPOCH + round(r[1] * 1e9)
            w.add_message(ids[TICK_TOPIC], lt, data, lt + 3000)
        ev = message_class(event_schema, "ecp210.Event")(t=0.004, kind="stop", text="done")
        w.add_message(ids[EVENT_TOPIC], EPOCH + 4_000_000, ev.SerializeToString(), 42)
        w.finish()
    log = read_log(path)
    assert np.array_equal(log.columns.T, rows)
    assert [(e.t, e.kind, e.text, e.wall_ns) for e in log.events] == [(0.004, "stop", "done", 42)]
    assert log.meta["driver_url"] == "sim://" and log.config["loop"]["rate"] == 1000.0
