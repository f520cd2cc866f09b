"""The C box's HEARTBEAT (issue 15, docs/protocol.md section 4): on the CAN wire every
``GenMsgCycleTime`` of the DBC from power-up, in the DBC's layout (decoded here by cantools from
the file itself), stamped on its grid, a late pass sending one and staying on the grid, across
the wrap of the 32-bit clock. Counted over runs of box time, never wall time."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import can
import cantools
import pytest
from firmware_build import build

import ecp210.drivers
from ecp210.drivers.box.cbox import WIRE_CAN, WIRE_SERIAL, CBox
from ecp210.drivers.box.cfirmware import CCanEmulator
from ecp210.drivers.canmsg import CanCodec
from ecp210.sim.settings import PlantSettings

pytestmark = pytest.mark.realtime

DB = cantools.database.load_file(str(Path(ecp210.drivers.__file__).with_name("ecp210.dbc")),
                                 strict=True)
HEARTBEAT = DB.get_message_by_name("HEARTBEAT")
PERIOD_US = HEARTBEAT.cycle_time * 1000
"""The DBC's period (µs)."""


@pytest.fixture(scope="module", autouse=True)
def host_library() -> None:
    build("host")


def make_box(now_us: int = 0, wires: int = WIRE_CAN) -> CBox:
    return CBox(counts_per_m1=1000.0, counts_per_m2=1000.0, newtons_per_count=1e-3,
                force_limit=2.0, max_counts=2000, watchdog_us=10_000, name="hb",
                wires=wires, now_us=now_us)


def beats(box: CBox) -> list[dict[str, Any]]:
    """The HEARTBEATs the box sent since the last call, decoded against the DBC."""
    return [DB.decode_message(fid, data, decode_choices=False, scaling=False)
            for fid, data in box.sent_can() if fid == HEARTBEAT.frame_id]


def run(box: CBox, start_us: int, stop_us: int, step_us: int) -> list[dict[str, Any]]:
    """Service passes every ``step_us`` of box time from ``start_us`` to ``stop_us`` (excl.)."""
    out = []
    for t in range(start_us, stop_us, step_us):
        box.inputs(t, 0, 0)
        box.service()
        out += beats(box)
    return out


def test_the_c_box_sends_its_heartbeat_at_the_dbc_period_from_power_up() -> None:
    box = make_box()
    got = run(box, 0, 3_000_000, 700)  # 3 s of box time, passes off the grid
    assert len(got) == 3_000_000 // PERIOD_US == 30
    assert [b["Counter"] for b in got] == list(range(30))
    assert [b["RigTime"] for b in got] == [k * PERIOD_US for k in range(30)]  # on the grid
    assert all(b["Version"] == 0 and not b["Enabled"] and not b["Streaming"] for b in got)


def test_a_late_pass_sends_one_heartbeat_on_the_grid_and_none_is_caught_up() -> None:
    box = make_box()
    got = run(box, 0, 150_000, 1000)  # 0 and 100 ms
    box.inputs(455_000, 0, 0)  # 3.5 periods late: one heartbeat, stamped 200 ms
    box.service()
    got += beats(box)
    got += run(box, 455_001, 700_000, 1000)  # 500 and 600 ms
    assert [(b["RigTime"], b["Counter"]) for b in got] == [
        (0, 0), (100_000, 1), (200_000, 2), (500_000, 3), (600_000, 4)]


def test_the_heartbeat_runs_across_the_32_bit_clock_wrap_and_its_counter_wraps() -> None:
    start = 2**32 - 1_050_000
    box = make_box(now_us=start)
    got = []
    for k in range(300):  # 30 s, a pass every 100 ms + 1 µs on the box's wrapping clock
        t = (start + k * (PERIOD_US + 1)) & 0xFFFFFFFF
        box.inputs(t, 0, 0)
        box.service()
        got += beats(box)
    assert len(got) == 300
    assert [b["Counter"] for b in got] == [k % 256 for k in range(300)]
    assert [b["RigTime"] for b in got] == [(start + k * PERIOD_US) % 2**24 for k in range(300)]


def test_the_heartbeat_carries_session_status_cmd_seq_and_stream() -> None:
    box = make_box()
    box.service()
    (first,) = beats(box)
    assert first["Version"] == 0  # no session
    box.can(*encode("HELLO", Version=2, Watchdog=250_000))
    box.can(*CanCodec().cmd(77, 5000, True))  # beyond the 2000-count limit: clipped
    box.can(*encode("STREAM", Period=10_000))
    box.sent_can()
    box.inputs(PERIOD_US, 0, 0)
    box.service()
    (on,) = beats(box)
    assert (on["Version"], on["Enabled"], on["Saturated"], on["Limit"], on["Streaming"],
            on["CmdSeq"], on["Watchdog"]) == (2, 1, 1, 0, 1, 77, 0)
    got = run(box, 2 * PERIOD_US, 3 * PERIOD_US + 1, 1000)  # no CMD for 250 ms: the watchdog
    assert (got[-1]["Watchdog"], got[-1]["Enabled"], got[-1]["CmdSeq"]) == (1, 0, 77)
    box.inputs(4 * PERIOD_US, 0, 0, limit=True)  # a limit switch: its fault replaces the trip
    box.service()
    (limit,) = beats(box)
    assert (limit["Limit"], limit["Fault"], limit["Watchdog"], limit["Enabled"]) == (1, 1, 0, 0)


def test_a_box_serving_the_serial_wire_only_sends_no_heartbeat() -> None:
    box = make_box(wires=WIRE_SERIAL)
    run(box, 0, 1_000_000, 5000)
    assert box.sent_can() == []


def test_the_c_can_emulator_puts_the_heartbeat_on_the_bus_at_the_dbc_period() -> None:
    """Through ``emulate can --firmware c``'s emulator, driven on box time (``periodic``)."""
    listener = can.Bus(interface="virtual", channel="c-heartbeat")
    em = CCanEmulator(PlantSettings(), interface="virtual", channel="c-heartbeat")
    try:
        for t_us in range(0, 2_000_000, 3_000):
            em.periodic(t_us * 1e-6)
        got = []
        while (msg := listener.recv(0.0)) is not None:
            got.append(DB.decode_message(msg.arbitration_id, bytes(msg.data),
                                         decode_choices=False, scaling=False))
    finally:
        em.close()
        listener.shutdown()
    assert em.heartbeats == len(got) == 2_000_000 // PERIOD_US
    assert [b["RigTime"] for b in got] == [k * PERIOD_US for k in range(20)]
    assert [b["Counter"] for b in got] == list(range(20))


def encode(name: str, **values: int) -> tuple[int, bytes]:
    msg = DB.get_message_by_name(name)
    return msg.frame_id, msg.encode(values, scaling=False)

