"""The CAN conventions of ``drivers/ecp210.dbc``, read from the file itself (issue 15): a
strict load, ids on a documented base away from CANopen's function codes, a cycle time and a
send type on every message, physical scaling where the scale is fixed, the heartbeat of the
Python box, of the C firmware's host build and of the STM32F4 build under QEMU as section 4
says, the base id movable on the host and the emulator, and ``docs/protocol.md`` saying what
the DBC says (issue 25 item 12)."""

from __future__ import annotations

import contextlib
import itertools
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import cantools
import pytest
from firmware_build import build
from qemu_box import qemu_can_box

import ecp210.drivers
from ecp210.drivers import open_driver
from ecp210.drivers.box.can_emulator import CanEmulator
from ecp210.drivers.box.cfirmware import CCanEmulator
from ecp210.drivers.canmsg import CanCodec
from ecp210.errors import ConfigError, DriverConfigError, DriverInitializationError
from ecp210.sim.settings import PlantSettings

pytestmark = pytest.mark.realtime

DBC = Path(ecp210.drivers.__file__).resolve().with_name("ecp210.dbc")
CANOPEN_UNUSED = range(0x101, 0x181)
"""CiA 301's reserved COB-IDs 0x101-0x180 (no predefined object, no configurable PDO/SDO)."""
CODEC = CanCodec()


@pytest.fixture(scope="module")
def db() -> cantools.database.can.Database:
    return cantools.database.load_file(str(DBC), strict=True)


def test_the_dbc_loads_strictly_and_names_its_base_id(db: cantools.database.can.Database) -> None:
    base = db.dbc.attributes["BaseId"].value
    ids = sorted(m.frame_id for m in db.messages)
    assert base == 0x110 and ids == list(range(base, base + len(ids)))  # base + offset 0..16
    assert all(not m.is_extended_frame and m.length <= 8 for m in db.messages)


def test_no_default_id_sits_on_canopen_function_codes(db: cantools.database.can.Database) -> None:
    for m in db.messages:
        assert not 0x000 <= m.frame_id <= 0x0FF, m.name  # NMT, SYNC, EMCY
        assert not 0x700 <= m.frame_id <= 0x7FF, m.name  # heartbeats, LSS
        assert m.frame_id in CANOPEN_UNUSED, m.name


def test_every_message_has_a_cycle_time_and_a_send_type(
        db: cantools.database.can.Database) -> None:
    for m in db.messages:
        attrs = m.dbc.attributes
        assert "GenMsgCycleTime" in attrs and "GenMsgSendType" in attrs, m.name
        cyclic = m.send_type in ("Cyclic", "CyclicIfActive")
        assert cyclic == (attrs["GenMsgCycleTime"].value > 0), m.name
    by_name = {m.name: m for m in db.messages}
    for name in ("CMD", "POLL", "SAMPLE", "STATUS", "TICK", "TICK_STATUS"):
        assert by_name[name].cycle_time == 1  # the 1 kHz loop
    hb = by_name["HEARTBEAT"]
    assert (hb.send_type, hb.cycle_time, hb.senders) == ("Cyclic", 100, ["RIG"])


def test_signals_carry_physical_scaling_and_units(db: cantools.database.can.Database) -> None:
    timed = 0
    for m in db.messages:
        for s in m.signals:
            if s.name in ("RigTime", "Watchdog", "Period") and s.length != 1:
                assert (s.scale, s.unit) == (1e-6, "s"), (m.name, s.name)  # µs on the wire
                timed += 1
            elif s.name.startswith("Enc") or s.name == "Force":
                assert s.unit == "count"  # the scale comes from INFO: not fixed
    assert timed == 6  # 3 RigTime, 2 Watchdog, STREAM Period
    # a physical decode gives seconds: 0x0186a0 µs of STATUS RigTime = 0.1 s
    status = db.get_message_by_name("STATUS")
    data = bytes([0, 0, 0, 0, 0xA0, 0x86, 0x01, 0])
    assert status.decode(data)["RigTime"] == pytest.approx(0.1)


def test_the_codec_moves_every_id_to_another_base() -> None:
    default, moved = CanCodec(), CanCodec(0x300)
    assert {n: i - 0x300 for n, i in moved.ids.items()} == {
        n: i - 0x110 for n, i in default.ids.items()}
    fid, data = moved.cmd(5, -3, True)
    assert fid == 0x301 and moved.decode(fid, data)[0] == "CMD"
    assert default.decode(fid, data) is None  # someone else's id for the default base
    for bad in (-1, 0x7F0):
        with pytest.raises(ConfigError, match="0x7ef"):
            CanCodec(bad)


def test_base_id_is_a_url_option(serve: Callable) -> None:
    em = serve(CanEmulator(PlantSettings(), interface="virtual", channel="base300",
                           base_id=0x300))
    assert em.url == "can://virtual/base300?base_id=0x300"
    with open_driver(em.url + "&watchdog=1&timeout=0.02") as d:
        assert d.info.protocol == 1 and d.read().seq == 1
    with pytest.raises(DriverInitializationError, match="base id 0x110"):
        open_driver("can://virtual/base300?watchdog=1").open()  # the default base: silence
    for bad, why in (("0x800", "0x7ef"), ("zz", "integer")):
        with pytest.raises(DriverConfigError, match=why):
            open_driver(f"can://virtual/x?base_id={bad}")


class Listener:
    """A bus node beside the box: sends raw frames, keeps every HEARTBEAT it hears."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.beats: list[dict[str, Any]] = []

    def send(self, frame: tuple[int, bytes]) -> None:
        fid, data = frame
        self.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))

    def hear(self) -> dict[str, Any]:
        """The next HEARTBEAT's signals (kept in :attr:`beats`)."""
        heartbeat = CODEC.ids["HEARTBEAT"]
        deadline = time.monotonic() + 20.0  # a stalled VM is not a failure
        while time.monotonic() < deadline:
            msg = self.bus.recv(0.5)
            if msg is not None and msg.arbitration_id == heartbeat:
                self.beats.append(CODEC.decode(heartbeat, bytes(msg.data))[1])
                return self.beats[-1]
        pytest.fail("no HEARTBEAT within 20 s")

    def beat_until(self, want: Callable[[dict[str, Any]], bool], beats: int) -> bool:
        """Whether one of the next ``beats`` HEARTBEATs satisfies ``want``."""
        return any(want(self.hear()) for _ in range(beats))


@pytest.mark.parametrize("kind", ["python", "c", pytest.param("qemu", marks=pytest.mark.slow)])
def test_every_box_sends_its_heartbeat_as_the_spec_says(serve: Callable, kind: str) -> None:
    """Section 4's heartbeat (issue 25 item 12: ``docs/hardware.md`` once said the C firmware
    sends none), on the Python box, the C firmware's host build and the STM32F4 build under
    QEMU (the core's CAN code on the ARM, its frames on the slcan wire of that build: QEMU
    models no CAN controller). From power-up, before any session: every 100 ms (the DBC's
    cycle time) on the box clock's grid, its counter stepping by 1, ``Version`` 0; in a
    session: its version, the status flags and the last ``CmdSeq``, ``Streaming`` while a
    stream runs; it does not feed the watchdog (an enabled box left without CMDs trips, and
    its heartbeat says so)."""
    with contextlib.ExitStack() as stack:
        if kind == "qemu":
            node = Listener(stack.enter_context(qemu_can_box()))
        else:
            if kind == "c":
                build("host")
            box = CCanEmulator if kind == "c" else CanEmulator
            node = Listener(can.Bus(interface="virtual", channel=f"hb{kind}"))
            stack.callback(node.bus.shutdown)
            serve(box(PlantSettings(), interface="virtual", channel=f"hb{kind}"))
        for _ in range(4):
            node.hear()
        assert all(b["Version"] == 0 and not b["Enabled"] for b in node.beats)  # no session
        node.send(CODEC.encode("HELLO", {"Version": 2, "Watchdog": 1_000_000}))
        node.send(CODEC.cmd(7, 0, True))
        assert node.beat_until(lambda b: b["Enabled"] and b["CmdSeq"] == 7, beats=5)
        assert node.beats[-1]["Version"] == 2 and not node.beats[-1]["Streaming"]
        node.send(CODEC.encode("STREAM", {"Period": 10_000}))
        assert node.beat_until(lambda b: b["Streaming"], beats=5)
        node.send(CODEC.encode("STREAM", {"Period": 0}))
        assert node.beat_until(lambda b: b["Watchdog"], beats=30)  # no CMD for the watchdog's W
    last = node.beats[-1]
    assert (last["Version"], last["Enabled"], last["CmdSeq"], last["Streaming"]) == (2, 0, 7, 0)
    counters = [b["Counter"] for b in node.beats]
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(counters))  # none lost
    t = [b["RigTime"] for b in node.beats]
    # on the box's 100 ms timer (a pass that came late sends once, on the grid)
    assert all((b - a) % 2**24 % 100_000 == 0 < (b - a) % 2**24 for a, b in itertools.pairwise(t))


def test_the_protocol_pages_id_table_is_the_dbc(db: cantools.database.can.Database) -> None:
    doc = (DBC.parents[1] / "docs" / "protocol.md").read_text()
    section = doc.split("## 4. CAN wire")[1].split("## 5.")[0]
    rows = [r.split("|")[1:6] for r in section.splitlines() if r.startswith("| +")]
    table = {name.strip(): (int(off.strip()[1:]), int(fid, 16), int(dlc))
             for off, fid, name, _, dlc in rows}
    base = db.dbc.attributes["BaseId"].value
    assert table == {m.name: (m.frame_id - base, m.frame_id, m.length) for m in db.messages}


def test_info_name_decodes_as_text_with_cantools_alone(
        db: cantools.database.can.Database, serve: Callable) -> None:
    """The emulator's INFO_NAME, caught on the bus after a HELLO, reads "emulator" through the
    DBC's value tables (each byte signal's character, NUL the empty string), and its bytes are
    the name's ASCII bytes, NUL padded, first character in byte 0 (the wire did not change)."""
    bus = can.Bus(interface="virtual", channel="infoname")
    em = serve(CanEmulator(PlantSettings(), interface="virtual", channel="infoname"))
    assert em is not None
    hello, name = db.get_message_by_name("HELLO"), db.get_message_by_name("INFO_NAME")
    try:
        bus.send(can.Message(arbitration_id=hello.frame_id, is_extended_id=False,
                             data=hello.encode({"Version": 1, "Watchdog": 0.3})))
        deadline, data = time.monotonic() + 20.0, None
        while data is None and time.monotonic() < deadline:
            msg = bus.recv(0.5)
            if msg is not None and msg.arbitration_id == name.frame_id:
                data = bytes(msg.data)
    finally:
        bus.shutdown()
    assert data == b"emulator"
    assert "".join(map(str, name.decode(data).values())) == "emulator"
    assert "".join(map(str, name.decode(b"box-7\0\0\0").values())) == "box-7"
    ascii_table = {0: ""} | {c: chr(c) for c in range(0x20, 0x7F) if chr(c) not in '"\\'}
    assert [dict(s.choices) for s in name.signals] == [ascii_table] * 8


HEX_SPAN = r"(0x[0-9A-Fa-f]+)-(0x[0-9A-Fa-f]+)"
"""A range of ids as the documents write it: ``0x101-0x180`` (both ends included)."""


def span(match: re.Match[str], group: int) -> range:
    """The ids from group ``group`` to ``group + 1`` of ``match``, both ends included."""
    return range(int(match[group], 16), int(match[group + 1], 16) + 1)


def test_the_protocol_page_and_the_dbc_agree_on_the_free_range_and_info_name(
        db: cantools.database.can.Database) -> None:
    """Issue 25 item 12, both sides read from the files: the range CANopen leaves unused is the
    same in ``docs/protocol.md`` section 4 and the DBC's bus comment, and holds the DBC's ids,
    which span what the page says; INFO_NAME is the page's layout in the DBC (its byte
    signals, first character in ``Name0``, no 64-bit integer), and the page's example name
    decodes as text through the DBC alone."""
    doc = (DBC.parents[1] / "docs" / "protocol.md").read_text()
    section = doc.split("## 4. CAN wire")[1].split("## 5.")[0]
    page = " ".join(section.split())
    stated = re.search(rf"the ids are {HEX_SPAN}: inside {HEX_SPAN}, which CANopen", page)
    in_dbc = re.search(rf"inside the range {HEX_SPAN} that CANopen", db.buses[0].comment or "")
    assert stated and in_dbc
    free = span(stated, 3)
    assert span(in_dbc, 1) == free
    ids = sorted(m.frame_id for m in db.messages)
    assert span(stated, 1) == range(ids[0], ids[-1] + 1) and set(ids) <= set(free)

    row = next(r.split("|") for r in section.splitlines() if r.split("|")[3:4] == [" INFO_NAME "])
    dlc, layout = int(row[5]), row[6]
    size = re.search(r"(\d+) ASCII bytes", layout)
    fields = re.findall(r"`u(\d+) Name(\d+)`", layout)
    assert size and len(fields) == 2 and f"first character in `Name{fields[0][1]}`" in layout
    (bits, first), (_, last) = fields
    want = [(f"Name{i}", 8 * k, int(bits), False, "little_endian")
            for k, i in enumerate(range(int(first), int(last) + 1))]
    name = db.get_message_by_name("INFO_NAME")
    assert len(want) == int(size[1]) == dlc == name.length
    assert [(s.name, s.start, s.length, s.is_signed, s.byte_order) for s in name.signals] == want
    example = re.search(r'is `"(\w+)"`', page)
    assert example and len(example[1]) <= dlc
    data = example[1].encode("ascii").ljust(dlc, b"\0")
    assert "".join(map(str, name.decode(data).values())) == example[1]
