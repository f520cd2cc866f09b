"""Damaged frames at both ends of both wires: the box never obeys a damaged command, the host
never takes a damaged, out-of-order or reserved-bit sample for a fresh one.

The box is the emulator's frame handler (``SerialEmulator.handle``, ``CanEmulator.handle``) fed
directly; the host is the real serial / CAN driver, whose rig end the test plays: on a socket
pair (serial) or python-can's virtual bus (CAN), the answer to the next POLL is put on the wire
before ``read`` is called. What the wire's check cannot see by design (a damaged CAN pair whose
8-bit check byte still matches, a CRC-16 collision) is computed independently and left out.
"""

from __future__ import annotations

import binascii
import itertools
import socket
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import can
import pytest
from cobs import cobs
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from test_protocol import FRAME_OF, body_of, damaged, oracle, received

from ecp210.drivers.base import RigInfo, Status
from ecp210.drivers.box.can_emulator import CanEmulator
from ecp210.drivers.box.emulator import SerialEmulator
from ecp210.drivers.can import CanDriver
from ecp210.drivers.canmsg import CanCodec
from ecp210.drivers.protocol import PROTOCOL_VERSION, Cmd, Hello, SampleFrame, encode
from ecp210.drivers.serial import SerialDriver
from ecp210.drivers.settings import DriverSettings
from ecp210.sample import Sample
from ecp210.sim.settings import PlantSettings

CPM1, CPM2 = 100_000.0, 200_000.0
INFO = RigInfo(PROTOCOL_VERSION, CPM1, CPM2, 1e-3, 20.0, 0.5, "pair")
PATIENT = DriverSettings(max_errors=10_000)
"""No fault however many reads miss."""
FRESH, MISS = 1.0, 0.002
"""Read timeouts (s): where a fresh sample is due (it is on the wire already, so the read
returns at once, unless this VM stalls), and where none is (the miss costs the timeout; a
stall can only make it a miss too)."""
codec = CanCodec()
_channels = itertools.count()


def check(data: bytes) -> int:
    """The CAN check byte as ``docs/protocol.md`` defines it: low byte of CRC-16/CCITT-FALSE."""
    return binascii.crc_hqx(data, 0xFFFF) & 0xFF


# -- the host's end ----------------------------------------------------------------------------


class PairSerial(SerialDriver):
    """The serial host driver on one end of a socket pair, the handshake skipped."""

    def __init__(self, sock: socket.socket) -> None:
        super().__init__("serial://pair", PATIENT, port="pair")
        self._sock = sock

    def _open_internal(self) -> RigInfo:
        self._fd = self._sock.fileno()
        return INFO

    def _close_internal(self) -> None:
        self._fd = -1


class PairCan(CanDriver):
    """The CAN host driver on a virtual bus of its own, the handshake skipped."""

    def __init__(self, channel: str) -> None:
        super().__init__(f"can://virtual/{channel}", PATIENT, interface="virtual",
                         channel=channel)

    def _handshake(self) -> RigInfo:
        return INFO


@contextmanager
def opened(drv: PairSerial | PairCan, box: Any, *release: Callable[[], None]) -> Iterator[Any]:
    """``(drv, box)`` with the driver open; closed and ``release`` called at the end."""
    try:
        drv.open()
        yield drv, box
    finally:
        drv.close()
        for r in release:
            r()


def serial_host() -> Any:
    host, box = socket.socketpair()
    return opened(PairSerial(host), box, host.close, box.close)


def can_host() -> Any:
    channel = f"damage-{next(_channels)}"
    box = can.Bus(interface="virtual", channel=channel)
    return opened(PairCan(channel), box, box.shutdown)


def serial_read(drv: PairSerial, box: socket.socket, wire: bytes, timeout: float) -> Sample:
    """Put ``wire`` (between delimiters) on the line, then read."""
    box.sendall(b"\x00" + wire + b"\x00")
    return drv.read(timeout)


def can_read(drv: PairCan, box: can.BusABC, frames: list[tuple[int, bytes]],
             timeout: float) -> Sample:
    """Put ``frames`` on the bus, then read."""
    for fid, data in frames:
        box.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
    return drv.read(timeout)


def fresh(s: Sample, seq: int, t_us: int, enc1: int, enc2: int, status: int) -> bool:
    """``s`` is the fresh sample those rig values make."""
    return (s.seq, s.status) == (seq, status) and (s.t, s.x1, s.x2) == pytest.approx(
        (t_us * 1e-6, enc1 / CPM1, enc2 / CPM2), rel=1e-12, abs=0.0)


def stale_copy(s: Sample, last: Sample) -> bool:
    return s == last._replace(status=last.status | Status.STALE)


T0 = 1_000_000
FIRST = (123, -456, int(Status.ENABLED))


@settings(max_examples=120, deadline=None)
@given(st.data())
def test_a_damaged_serial_sample_never_gives_a_fresh_sample_with_wrong_values(
        data: st.DataObject) -> None:
    values = data.draw(FRAME_OF[SampleFrame])
    frame = values._replace(seq=2, cmd_seq=0)
    good = cobs.encode(body_of(frame))
    _, wire = data.draw(damaged(st.just(frame)))
    chunks = received(wire)
    assume(all(oracle(c) is None or c == good for c in chunks))  # a CRC collision: by design
    with serial_host() as (drv, box):
        first = serial_read(drv, box, encode(SampleFrame(1, 0, T0, *FIRST))[:-1], FRESH)
        assert fresh(first, 1, T0, *FIRST)
        due = good in chunks and (frame.t_us - T0) % 2**32 < 2**31
        s = serial_read(drv, box, wire, FRESH if due else MISS)
    if due:
        t_us = T0 + (frame.t_us - T0) % 2**32
        assert fresh(s, 2, t_us, frame.enc1, frame.enc2, frame.status)
    else:
        assert stale_copy(s, first)


@settings(max_examples=120, deadline=None)
@given(st.integers(1, 2**23 - 1), st.integers(-2**23, 2**23 - 1),
       st.integers(-2**23, 2**23 - 1), st.integers(0, 0x3F),
       st.lists(st.tuples(st.integers(0, 15), st.integers(1, 255)), min_size=1, max_size=3))
def test_a_damaged_can_pair_never_gives_a_fresh_sample_with_wrong_values(
        dt: int, enc1: int, enc2: int, status: int,
        flips: list[tuple[int, int]]) -> None:
    (sid, s_data), (tid, t_data) = codec.sample(2, 0, T0 + dt, enc1, enc2, status)
    pair = bytearray(s_data + t_data)
    for at, xor in flips:
        pair[at] ^= xor
    s_bad, t_bad = bytes(pair[:8]), bytes(pair[8:])
    assume(s_bad + t_bad != s_data + t_data)
    # by design undetectable: the check byte still matches, the reserved bits are clear and
    # both halves still answer POLL 2
    assume(not (t_bad[7] == check(s_bad + t_bad[:7]) and not s_bad[1] & 0xC0
                and s_bad[0] == 2 and t_bad[:2] == b"\x02\x00"))
    with can_host() as (drv, box):
        first = can_read(drv, box, list(codec.sample(1, 0, T0, *FIRST)), FRESH)
        assert fresh(first, 1, T0, *FIRST)
        s = can_read(drv, box, [(sid, s_bad), (tid, t_bad)], MISS)
    assert stale_copy(s, first)


def test_can_host_takes_an_undamaged_pair() -> None:
    """The harness above can see a fresh sample (so its stale verdicts mean something)."""
    with can_host() as (drv, box):
        can_read(drv, box, list(codec.sample(1, 0, T0, *FIRST)), FRESH)
        s = can_read(drv, box, list(codec.sample(2, 0, T0 + 1000, 7, -8, 1)), FRESH)
    assert fresh(s, 2, T0 + 1000, 7, -8, 1)


# -- out-of-order rig time and reserved status bits (both wires) -------------------------------


def test_serial_sample_older_than_the_last_is_stale_across_the_wrap() -> None:
    wrap = 2**32
    with serial_host() as (drv, box):
        def answer(seq: int, t_us: int, status: int = 1, timeout: float = FRESH) -> Sample:
            frame = SampleFrame(seq, 0, t_us, 10, 20, status)
            return serial_read(drv, box, encode(frame)[:-1], timeout)

        a = answer(1, wrap - 0x100)
        b = answer(2, 0x10)  # 0x110 µs later, across the wrap
        assert b.t - a.t == pytest.approx(0x110 * 1e-6) and not b.status & Status.STALE
        c = answer(3, wrap - 0x10, timeout=MISS)  # older than b: went back 0x20 µs
        assert stale_copy(c, b) and drv.stats.seq_gaps == 1
        d = answer(4, 0x20)
        assert d.seq == 4 and d.t - b.t == pytest.approx(0x10 * 1e-6)
        before = drv.stats.protocol_errors
        for k, bit in enumerate((0x40, 0x80), start=5):
            assert stale_copy(answer(k, 0x30 + k, 1 | bit, MISS), d)
        assert drv.stats.protocol_errors == before + 2


def test_can_sample_older_than_the_last_is_stale_across_the_wrap() -> None:
    wrap = 2**24
    with can_host() as (drv, box):
        def answer(seq: int, t_us: int, status: int = 1, timeout: float = FRESH) -> Sample:
            return can_read(drv, box, list(codec.sample(seq, 0, t_us, 10, 20, status)), timeout)

        a = answer(1, wrap - 0x100)
        b = answer(2, 0x10)
        assert b.t - a.t == pytest.approx(0x110 * 1e-6) and not b.status & Status.STALE
        c = answer(3, wrap - 0x10, timeout=MISS)
        assert stale_copy(c, b) and drv.stats.seq_gaps == 1
        d = answer(4, 0x20)
        assert d.seq == 4 and d.t - b.t == pytest.approx(0x10 * 1e-6)
        before = drv.stats.protocol_errors
        for k, bit in enumerate((0x40, 0x80), start=5):
            (sid, s), status_frame = codec.sample(k, 0, 0x30 + k, 10, 20, 1)
            s = bytes([s[0], s[1] | bit]) + s[2:]  # a reserved bit of byte 1 (bits 14-15)
            fid, t = status_frame
            t = t[:7] + bytes([check(s + t[:7])])  # a valid check: only the bit is wrong
            assert stale_copy(can_read(drv, box, [(sid, s), (fid, t)], MISS), d)
        assert drv.stats.protocol_errors == before + 2


# -- the box's end -----------------------------------------------------------------------------


@settings(max_examples=120, deadline=None)
@given(st.data())
def test_a_damaged_serial_cmd_is_never_obeyed_by_the_box(data: st.DataObject) -> None:
    cmd = data.draw(FRAME_OF[Cmd].filter(lambda c: c.enable and c.counts))
    good = cobs.encode(body_of(cmd))
    _, wire = data.draw(damaged(st.just(cmd)))
    chunks = received(wire)
    assume(all(oracle(c) is None or c == good for c in chunks))  # a CRC collision: by design
    trace: list[tuple[float, int]] = []
    em = SerialEmulator(PlantSettings(), trace=trace)
    try:
        em.handle(encode(Hello(PROTOCOL_VERSION, 500_000))[:-1], 0.0)
        for c in chunks:
            em.handle(c, 1e-3)
        assert em.stats.commands == chunks.count(good)
        em.handle(good, 2e-3)  # and the harness does see an obeyed command
        assert trace[-1] == (2e-3, cmd.counts)
    finally:
        em.close()


@settings(max_examples=120, deadline=None)
@given(st.integers(0, 0xFFFF), st.integers(-0x8000, 0x7FFF).filter(bool),
       st.lists(st.tuples(st.integers(0, 5), st.integers(1, 255)), min_size=1, max_size=3),
       st.integers(0, 6))
def test_a_damaged_can_cmd_is_never_obeyed_by_the_box(seq: int, counts: int,
                                                      flips: list[tuple[int, int]],
                                                      length: int) -> None:
    fid, good = codec.cmd(seq, counts, True)
    bad = bytearray(good)
    for at, xor in flips:
        bad[at] ^= xor
    bad = bytes(bad[:length])
    assume(bad != good)
    assume(not (len(bad) == 6 and bad[5] == check(bad[:5])))  # check byte collision: by design
    trace: list[tuple[float, int]] = []
    em = CanEmulator(PlantSettings(), interface="virtual", channel=f"box-{next(_channels)}",
                     trace=trace)
    try:
        em.handle(*codec.encode("HELLO", {"Version": PROTOCOL_VERSION, "Watchdog": 500_000}),
                  0.0)
        em.handle(fid, bad, 1e-3)
        assert em.stats.commands == 0 and trace == []
        em.handle(fid, good, 2e-3)
        assert trace == [(2e-3, counts)]
    finally:
        em.close()
