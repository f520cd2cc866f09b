"""Conformance of a rig to docs/protocol.md, spoken frame by frame (no host driver in between).

Three boxes are checked: the Python emulator (``ecp210 emulate serial``), the C core of
``firmware/`` on the host (``ecp210 emulate serial --firmware c``) and the ARM binary of the
STM32F4 port under ``qemu-system-arm -M netduinoplus2`` (its USART1 on a pseudo-terminal, its
encoder and E-stop inputs set by the debug frame STIM that only that build accepts). To check a
real interface box instead: ``ECP210_RIG_PORT=/dev/ttyUSB0 [ECP210_RIG_BAUD=1000000] python -m
pytest tests/test_protocol_conformance.py`` -- every command sent is 0 N, so the carts do not
move (the cases that need moving carts or an E-stop press are skipped there; ``ecp210 rig check``
covers them).

The version 2 cases (box-timed streaming, ``docs/protocol.md`` section 7) and the version 3
ones (zeroing the encoders, storing their scales, section 8) run against the same three boxes
(or the real box, which must then speak that version).
"""

from __future__ import annotations

import itertools
import math
import os
import re
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest
import serial
from firmware_build import build
from qemu_box import end_box, start_qemu

from ecp210.drivers.base import Status
from ecp210.drivers.protocol import (
    DELIMITER,
    FAULT_CODES,
    PROTOCOL_STREAM,
    PROTOCOL_VERSION,
    PROTOCOL_ZERO,
    Cmd,
    Deframer,
    Fault,
    Hello,
    Info,
    Poll,
    SampleFrame,
    Scales,
    Stream,
    Tick,
    Zero,
    Zeroed,
    clip_counts,
    decode,
    encode,
)
from ecp210.errors import ProtocolError

pytestmark = pytest.mark.realtime

WATCHDOG_US = 100_000
"""Requested watchdog period (100 ms: a stalled test VM must not trip it by accident)."""
PATIENCE = 2.0
"""How long to wait for an answer (s): a stall of the VM (or of QEMU) is not a failure."""
STIM = 0x7E
"""Debug frame of the QEMU build: u32 enc1, u32 enc2 (raw 16-bit counters), u8 inputs."""


class RawLink:
    """Frames to and from the rig, nothing else."""

    def __init__(self, port: str, baud: int) -> None:
        self.ser = serial.Serial(port, baud, timeout=0.01)
        self.ser.reset_input_buffer()
        self.deframer = Deframer()
        self.chunks: list[bytes] = []

    def send(self, frame: object, flip: int | None = None) -> None:
        wire = bytearray(DELIMITER + encode(frame))  # type: ignore[arg-type]
        if flip is not None:
            wire[flip] ^= 0x5A
        self.ser.write(bytes(wire))

    def send_body(self, body: bytes) -> None:
        """``type | payload`` with a correct CRC, whatever its type or length."""
        from binascii import crc_hqx

        from cobs import cobs

        body += crc_hqx(body, 0xFFFF).to_bytes(2, "little")
        self.ser.write(DELIMITER + cobs.encode(body) + DELIMITER)

    def send_bytes(self, data: bytes) -> None:
        self.ser.write(data)

    def drain(self) -> None:
        """Forget everything received so far."""
        time.sleep(0.05)
        self.ser.reset_input_buffer()
        self.deframer = Deframer()
        self.chunks.clear()

    def expect(self, kind: type, timeout: float = PATIENCE) -> object:
        """The next frame of ``kind``; frames of other kinds and bad frames are skipped."""
        deadline = time.monotonic() + timeout
        while True:
            while self.chunks:  # what came already first: a stream's TICKs queue up
                try:
                    frame = decode(self.chunks.pop(0))
                except ProtocolError:
                    continue
                if isinstance(frame, kind):
                    return frame
            if time.monotonic() >= deadline:
                pytest.fail(f"no {kind.__name__} frame within {timeout} s")
            self.chunks += self.deframer.feed(self.ser.read(max(1, self.ser.in_waiting)))

    def hello(self, version: int = PROTOCOL_VERSION, watchdog_us: int = WATCHDOG_US) -> Info:
        self.send(Hello(version, watchdog_us))
        return self.expect(Info)  # type: ignore[return-value]

    def poll(self, seq: int) -> SampleFrame:
        self.send(Poll(seq))
        while True:
            s = self.expect(SampleFrame)
            if s.seq == seq:  # type: ignore[attr-defined]
                return s  # type: ignore[return-value]

    def hold(self, counts: int, seconds: float, seq: int = 100) -> int:
        """Command ``counts`` every 10 ms for ``seconds``; returns the next seq."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.send(Cmd(seq & 0xFFFF, counts, True))
            seq += 1
            time.sleep(0.01)
        return seq

    def close(self) -> None:
        self.send(Cmd(0xFFFF, 0, False))
        self.ser.close()


@dataclass
class Box:
    kind: str
    """python, c, qemu or rig."""
    link: RawLink
    counters: tuple[int, int] = (0, 0)
    """The QEMU build's stand-in counters, as last set."""
    proc: subprocess.Popen[str] | None = None
    """The box's process (an emulator, QEMU); None for a real box."""

    def stim(self, enc1: int, enc2: int, estop: bool = False, limit: bool = False) -> None:
        """Set the QEMU build's stand-in counters (positions modulo 2^16) and inputs."""
        self.counters = (enc1, enc2)
        self.link.send_body(bytes((STIM,)) + struct.pack("<IIB", enc1 & 0xFFFF, enc2 & 0xFFFF,
                                                         estop | limit << 1))


def rig_port() -> tuple[str, int]:
    """The real box's port and line rate (``ECP210_RIG_PORT``, ``ECP210_RIG_BAUD``)."""
    return os.environ["ECP210_RIG_PORT"], int(os.environ.get("ECP210_RIG_BAUD", "1000000"))


def boxes() -> list[object]:
    """The boxes to check; the ARM binary under QEMU is slow to start and real-time. The fast
    subset checks the C core, the firmware itself (the Python model is held to it case by case
    in test_firmware_differential.py); the whole suite checks all three."""
    if os.environ.get("ECP210_RIG_PORT"):
        return ["rig"]
    return [pytest.param("python", marks=pytest.mark.slow), "c",
            pytest.param("qemu", marks=pytest.mark.slow)]


def start_emulator(*extra: str) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen([sys.executable, "-m", "ecp210", "emulate", "serial",
                             *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    url = proc.stdout.readline().strip()  # type: ignore[union-attr]
    assert url.startswith("serial://"), proc.stderr.read()  # type: ignore[union-attr]
    return proc, url[len("serial://"):]


def first_info(link: RawLink) -> None:
    """QEMU notices a new reader of its pty within ~1 s; until then its output is lost."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        link.send(Hello(PROTOCOL_VERSION, WATCHDOG_US))
        try:
            link.expect(Info, timeout=0.5)
            return
        except pytest.fail.Exception:
            continue
    pytest.fail("the QEMU box answered no HELLO within 60 s")


def release(link: RawLink, proc: subprocess.Popen[str] | None) -> None:
    """0 N, the port closed, the box's process ended."""
    link.close()
    if proc is not None:
        end_box(proc)


@pytest.fixture(scope="module", params=boxes())
def box(request: pytest.FixtureRequest) -> Iterator[Box]:
    kind = request.param
    proc = None
    if kind == "rig":
        port, baud = rig_port()
    elif kind == "qemu":
        (proc, port, _), baud = start_qemu(), 1_000_000
    else:
        if kind == "c":
            build("host")
        (proc, port), baud = start_emulator(*(["--firmware", "c"] if kind == "c" else [])), \
            1_000_000
    link = RawLink(port, baud)
    if kind == "qemu":
        first_info(link)
    yield Box(kind, link, proc=proc)
    release(link, proc)


@pytest.fixture
def link(box: Box) -> Iterator[RawLink]:
    box.link.drain()
    yield box.link
    box.link.send(Cmd(0xFFFF, 0, False))


def moving(box: Box) -> None:
    if box.kind == "rig":
        pytest.skip("moves the carts or presses the E-stop: `ecp210 rig check` covers it")


def no_frame(link: RawLink, kind: type, timeout: float = 0.3) -> bool:
    """No frame of ``kind`` arrives within ``timeout`` s."""
    try:
        link.expect(kind, timeout=timeout)
    except pytest.fail.Exception:
        return True
    return False


def test_handshake_reports_version_scales_and_adopts_the_watchdog(link: RawLink) -> None:
    info = link.hello()
    assert info.version == PROTOCOL_VERSION
    assert info.counts_per_m1 >= 0 and info.counts_per_m2 >= 0 and info.newtons_per_count >= 0
    assert info.force_limit > 0
    assert info.watchdog_us == WATCHDOG_US
    assert link.hello(watchdog_us=0).watchdog_us > 0  # 0 asks for the rig's default


def test_poll_answers_a_sample_echoing_seq_and_the_last_command(link: RawLink) -> None:
    link.hello()
    s0 = link.poll(40000)
    assert s0.cmd_seq == 0 and not s0.status & Status.ENABLED  # HELLO disables
    link.send(Cmd(7, 0, True))
    s1 = link.poll(40001)
    assert s1.cmd_seq == 7 and s1.status & Status.ENABLED
    time.sleep(0.02)
    s2 = link.poll(40002)
    assert s2.t_us - s1.t_us >= 20_000  # rig clock in µs, at least the wall time slept
    for seq in (0xFFFF, 0):  # seq wraps at 16 bits
        assert link.poll(seq).seq == seq


def test_the_rig_clock_counts_microseconds_of_wall_time(link: RawLink) -> None:
    """Over 1.5 s the rig clock advances by the wall time between the two POLLs' arrivals,
    which lies between (second sent - first answered) and (second answered - first sent)."""
    link.hello()
    sent_a = time.monotonic()
    a = link.poll(1)
    got_a = time.monotonic()
    time.sleep(1.5)
    sent_b = time.monotonic()
    b = link.poll(2)
    got_b = time.monotonic()
    elapsed = ((b.t_us - a.t_us) & 0xFFFFFFFF) / 1e6
    assert 0.99 * (sent_b - got_a) <= elapsed <= 1.01 * (got_b - sent_a)


def test_watchdog_trips_latches_and_rearms_with_enable_zero(link: RawLink) -> None:
    link.hello()
    link.send(Cmd(1, 0, True))
    assert link.poll(1).status & Status.ENABLED
    time.sleep(3 * WATCHDOG_US / 1e6)  # no CMD for longer than the watchdog period
    s = link.poll(2)
    assert s.status & Status.WATCHDOG and not s.status & Status.ENABLED
    link.send(Cmd(2, 0, True))  # enable alone does not clear the latch
    assert link.poll(3).status & Status.WATCHDOG
    link.send(Cmd(3, 0, False))
    s = link.poll(4)
    assert not s.status & (Status.WATCHDOG | Status.ENABLED)
    link.send(Cmd(4, 0, True))
    assert link.poll(5).status & Status.ENABLED


def test_a_hello_also_clears_the_watchdog_latch(link: RawLink) -> None:
    link.hello()
    link.send(Cmd(1, 0, True))
    time.sleep(3 * WATCHDOG_US / 1e6)
    assert link.poll(1).status & Status.WATCHDOG
    link.hello()
    s = link.poll(2)
    assert not s.status & (Status.WATCHDOG | Status.ENABLED) and s.cmd_seq == 0


def test_commands_faster_than_the_watchdog_keep_it_quiet(link: RawLink) -> None:
    link.hello(watchdog_us=300_000)
    for seq in range(1, 31):
        link.send(Cmd(seq, 0, True))
        time.sleep(0.01)
    s = link.poll(9)
    assert s.cmd_seq == 30 and s.status & Status.ENABLED and not s.status & Status.WATCHDOG


@pytest.mark.parametrize("feed", ["polls", "corrupted commands"])
def test_only_valid_commands_feed_the_watchdog(link: RawLink, feed: str) -> None:
    link.hello()
    link.send(Cmd(1, 0, True))
    end = time.monotonic() + 3 * WATCHDOG_US / 1e6
    seq = 10
    while time.monotonic() < end:
        if feed == "polls":
            link.poll(seq)
        else:
            link.send(Cmd(seq, 0, True), flip=4)
        seq += 1
        time.sleep(0.01)
    s = link.poll(1)
    assert s.status & Status.WATCHDOG and s.cmd_seq == 1


def test_version_mismatch_is_rejected_and_commands_ignored(link: RawLink) -> None:
    link.send(Hello(PROTOCOL_VERSION + 98, WATCHDOG_US))
    fault = link.expect(Fault)
    assert FAULT_CODES[fault.code] == "version"  # type: ignore[attr-defined]
    assert link.expect(Info).version == PROTOCOL_VERSION  # type: ignore[attr-defined]
    link.send(Cmd(5, 0, True))
    assert not link.poll(11).status & Status.ENABLED
    link.hello()  # a supported HELLO opens the session again
    link.send(Cmd(6, 0, True))
    assert link.poll(12).status & Status.ENABLED


# -- the spec's fixed points (issue 25, items 1-12; docs/protocol.md) --------------------------

def test_a_rejected_hello_says_the_versions_served_whole_then_info_version_1(
        link: RawLink) -> None:
    """FAULT(version) whose detail, for the longest version number, still ends with the
    versions the box serves; then INFO with version 1, no session (issue 25 items 1 and 8)."""
    link.send(Hello(65535, WATCHDOG_US))
    fault = link.expect(Fault)
    assert FAULT_CODES[fault.code] == "version"  # type: ignore[attr-defined]
    assert fault.detail.startswith("version 65535")  # type: ignore[attr-defined]
    assert re.search(r"rig 1(/2(/3)?)?$", fault.detail)  # type: ignore[attr-defined]
    assert link.expect(Info).version == PROTOCOL_VERSION  # type: ignore[attr-defined]


def test_a_watchdog_trip_sends_no_fault_frame_the_flag_tells(link: RawLink) -> None:
    """The trip shows as WATCHDOG in the samples, without a FAULT frame (issue 25 item 3)."""
    link.hello()
    link.send(Cmd(1, 0, True))
    time.sleep(3 * WATCHDOG_US / 1e6)
    s = link.poll(1)
    assert s.status & (Status.WATCHDOG | Status.FAULT) == Status.WATCHDOG
    with pytest.raises(pytest.fail.Exception):
        link.expect(Fault, timeout=0.3)


def test_a_watchdog_below_1_ms_is_raised_to_1_ms(link: RawLink) -> None:
    """A HELLO asking for 1 µs gets 1 ms, and INFO says so (issue 25 item 7)."""
    assert link.hello(watchdog_us=1).watchdog_us == 1000
    assert link.hello(watchdog_us=999).watchdog_us == 1000
    assert link.hello(watchdog_us=1000).watchdog_us == 1000


def test_a_hello_does_not_zero_the_encoders(box: Box, link: RawLink) -> None:
    """Positions count from power-up; a HELLO leaves them (issue 25 item 10)."""
    link.hello()
    if box.kind == "qemu":
        box.stim(1234, -4321)
    before = link.poll(1)
    link.hello()
    after = link.poll(2)
    assert (after.enc1, after.enc2) == (before.enc1, before.enc2)
    if box.kind == "qemu":
        assert (after.enc1, after.enc2) == (1234, -4321)
        box.stim(0, 0)


def test_the_clip_is_n_max_of_the_info_values_exactly(box: Box, link: RawLink) -> None:
    """``N_max`` from INFO's float32 values (``clip_counts``): -N_max is obeyed unclipped,
    -(N_max + 1) is clipped and flagged (issue 25 item 11)."""
    moving(box)
    info = link.hello()
    top = clip_counts(info.force_limit, info.newtons_per_count)
    assert top > 0
    link.send(Cmd(1, -top, True))
    assert not link.poll(1).status & Status.SATURATED
    link.send(Cmd(2, -top - 1, True))
    assert link.poll(2).status & Status.SATURATED
    link.send(Cmd(3, 0, False))


def test_a_corrupted_command_is_not_obeyed(link: RawLink) -> None:
    link.hello()
    link.send(Cmd(21, 0, True))
    assert link.poll(1).cmd_seq == 21
    link.send(Cmd(22, 0, False), flip=4)  # one byte of the frame altered
    s = link.poll(2)
    assert s.cmd_seq == 21 and s.status & Status.ENABLED


@pytest.mark.parametrize("body", [
    bytes((0x02, 22, 0, 0, 0, 0x03)),     # CMD flag bit 1 set
    bytes((0x02, 22, 0, 0, 0, 0, 0)),     # CMD one byte too long
    bytes((0x02, 22, 0, 0, 0)),           # CMD one byte too short
    bytes((0x05, 22, 0, 0, 0, 0)),        # no such frame type
], ids=["flags", "long", "short", "type"])
def test_a_frame_with_a_valid_crc_but_a_bad_layout_is_dropped(link: RawLink, body: bytes) -> None:
    """Section 3's receiver: such a frame is dropped and changes nothing. ``flags`` is the
    serial side of issue 25 item 9 (a reserved CMD bit makes the frame invalid); its CAN side
    is ``test_can_stream.py``, on the same three boxes (QEMU's over the slcan wire of its
    build: QEMU models no CAN controller)."""
    link.hello()
    link.send(Cmd(21, 0, True))
    link.send_body(body)
    s = link.poll(3)
    assert s.cmd_seq == 21 and s.status & Status.ENABLED


def test_the_rig_resynchronises_after_garbage(link: RawLink) -> None:
    link.hello()
    link.send_bytes(bytes(range(1, 200)) + b"\x55" * 100)  # no delimiter, longer than a frame
    link.send(Poll(77))
    assert link.poll(78).seq == 78


def test_a_command_beyond_the_force_limit_is_clipped_and_flagged(box: Box,
                                                                  link: RawLink) -> None:
    moving(box)
    info = link.hello()
    limit = round(info.force_limit / info.newtons_per_count)
    link.send(Cmd(1, -min(limit + 10, 32768), True))
    assert link.poll(1).status & Status.SATURATED
    link.send(Cmd(2, 0, True))
    assert not link.poll(2).status & Status.SATURATED


def test_encoders_count_both_ways_across_counter_wrap_with_sign(box: Box,
                                                                link: RawLink) -> None:
    moving(box)
    link.hello()
    if box.kind == "qemu":  # exact counts through the stand-in's 16-bit counters
        path = [*range(0, 150_001, 30_000), *range(150_000, -150_001, -25_000)]
        for i, pos in enumerate(path):
            box.stim(pos, -pos)
            s = link.poll(i)
            assert (s.enc1, s.enc2) == (pos, -pos)
        box.stim(0, 0)
        return
    # the emulators: cart 1 pushed by the SIL plant's motor, +x then -x past the origin
    info = link.hello()
    push = round(2.0 / info.newtons_per_count)
    start = link.poll(1).enc1
    seq = link.hold(push, 0.3)
    forward = link.poll(2).enc1
    link.hold(-push, 0.8, seq)
    back = link.poll(3).enc1
    link.send(Cmd(9, 0, False))
    assert forward > start + 100  # a positive force moves cart 1 towards +x: counts up
    assert back < 0 < forward and abs(back) < 0.1 * info.counts_per_m1  # below 0, signed


ESTOP_LATCH = Status.FAULT | Status.ESTOP | Status.ENABLED
"""The flags of an E-stop case: FAULT | ESTOP while latched, ENABLED once re-armed."""


def rearm(link: RawLink, how: str, seq: int) -> None:
    """The host's re-arm: a CMD with ``enable = 0``, or a HELLO."""
    if how == "HELLO":
        link.hello()
    else:
        link.send(Cmd(seq, 0, False))


@pytest.mark.parametrize("how", ["enable 0", "HELLO"])
def test_an_estop_press_latches_fault_and_rearms_only_once_released(box: Box, link: RawLink,
                                                                    how: str) -> None:
    """Rule 6 and the status table's ESTOP (issue 25 item 2): ESTOP is the latched E-stop
    fault, not the input. The loop opening sets FAULT | ESTOP and sends one FAULT(2); a
    re-arm (a CMD with enable = 0, or a HELLO) while the loop is open leaves both latched and
    sends no second FAULT frame; with the loop closed again both stay set until a re-arm,
    which then clears them. QEMU's loop is held open through STIM; the emulators' E-stop is
    pressed and released at once (``--estop-at``), so their loop is closed before the first
    sample after the press."""
    moving(box)
    if box.kind != "qemu":
        estop_on_its_own_emulator(box.kind, how)
        return
    link.hello()
    link.send(Cmd(1, 0, True))
    box.stim(0, 0, estop=True)
    fault = link.expect(Fault)
    assert FAULT_CODES[fault.code] == "estop"  # type: ignore[attr-defined]
    rearm(link, how, 2)  # the loop still open: the latch stays, no second FAULT frame
    assert no_frame(link, Fault)
    assert link.poll(1).status & ESTOP_LATCH == Status.FAULT | Status.ESTOP
    box.stim(0, 0)  # the loop closed again: the latch is not the input
    assert link.poll(2).status & ESTOP_LATCH == Status.FAULT | Status.ESTOP
    rearm(link, how, 3)
    link.send(Cmd(4, 0, True))
    assert link.poll(3).status & ESTOP_LATCH == Status.ENABLED
    assert no_frame(link, Fault)


def estop_on_its_own_emulator(kind: str, how: str) -> None:
    """The emulators press (and release) their E-stop once, ``--estop-at`` after the first
    handshake: a fresh one for this case."""
    proc, port = start_emulator("--estop-at", "0.3",
                                *(["--firmware", "c"] if kind == "c" else []))
    link = RawLink(port, 1_000_000)
    try:
        link.hello()
        seq = link.hold(0, 0.6)
        fault = link.expect(Fault)
        assert FAULT_CODES[fault.code] == "estop"  # type: ignore[attr-defined]
        # the loop is closed again already: the latch is not the input
        assert link.poll(1).status & ESTOP_LATCH == Status.FAULT | Status.ESTOP
        link.send(Cmd(seq, 0, True))  # latched: ignored
        assert link.poll(2).status & ESTOP_LATCH == Status.FAULT | Status.ESTOP
        rearm(link, how, seq + 1)
        link.send(Cmd(seq + 2, 0, True))
        assert link.poll(3).status & ESTOP_LATCH == Status.ENABLED
        assert no_frame(link, Fault)
    finally:
        link.close()
        proc.terminate()
        proc.communicate(timeout=10)


def test_a_limit_switch_trips_to_0_n_and_latches_like_the_estop(box: Box, link: RawLink) -> None:
    """Section 2, rule 6: a limit input becoming active -> 0 N, FAULT | LIMIT latched, one
    FAULT(4); a re-arm while it is still active is refused."""
    moving(box)
    if box.kind != "qemu":
        limit_on_its_own_emulator(box.kind)
        return
    link.hello()
    link.send(Cmd(1, 100, True))
    assert link.poll(1).status & Status.ENABLED
    box.stim(0, 0, limit=True)
    fault = link.expect(Fault)
    assert FAULT_CODES[fault.code] == "limit"  # type: ignore[attr-defined]
    link.send(Cmd(2, 100, True))  # latched: not obeyed
    link.send(Cmd(3, 0, False))  # still active: the latch stays
    s = link.poll(2)
    assert s.status & (Status.FAULT | Status.LIMIT | Status.ENABLED) == Status.FAULT | Status.LIMIT
    box.stim(0, 0)
    link.send(Cmd(4, 0, False))
    link.send(Cmd(5, 0, True))
    assert link.poll(3).status & (Status.FAULT | Status.LIMIT | Status.ENABLED) == Status.ENABLED


def limit_on_its_own_emulator(kind: str) -> None:
    """The emulators' limit switches close beyond the carts' travel: cart 1 pushed onto one
    (the plant has no restoring force, so it stays there) on a fresh emulator."""
    proc, port = start_emulator(*(["--firmware", "c"] if kind == "c" else []))
    link = RawLink(port, 1_000_000)
    try:
        info = link.hello()
        push = round(0.5 * info.force_limit / info.newtons_per_count)
        deadline = time.monotonic() + 20.0
        seq = 1
        fault = None
        while fault is None and time.monotonic() < deadline:
            link.send(Cmd(seq, push, True))
            seq += 1
            time.sleep(0.01)
            link.chunks += link.deframer.feed(link.ser.read(link.ser.in_waiting))
            found = [f for f in map(decode, link.chunks) if isinstance(f, Fault)]
            fault = found[0] if found else None
        assert fault is not None, "no FAULT while pushing cart 1 for 20 s"
        assert FAULT_CODES[fault.code] == "limit"
        link.chunks.clear()
        s = link.poll(1)
        assert s.status & (Status.FAULT | Status.LIMIT | Status.ENABLED) == \
            Status.FAULT | Status.LIMIT
        link.send(Cmd(seq, 0, False))  # the cart is still on the switch: the latch stays
        link.send(Cmd(seq + 1, push, True))
        assert link.poll(2).status & (Status.FAULT | Status.ENABLED) == Status.FAULT
    finally:
        link.close()
        proc.terminate()
        proc.communicate(timeout=10)


def test_a_hung_main_loop_is_reset_by_the_hardware_watchdog(box: Box) -> None:
    """Section 2, rule 7: the emulators' ``--hang-at`` stops the box's main loop; its hardware
    watchdog resets it: FAULT(255, "watchdog reset"), 0 N, no session (a CMD is ignored)."""
    moving(box)
    if box.kind == "qemu":
        pytest.skip("QEMU's netduinoplus2 models no IWDG: the host port's model and the "
                    "harness check the ports")
    proc, port = start_emulator("--hang-at", "0.3",
                                *(["--firmware", "c"] if box.kind == "c" else []))
    link = RawLink(port, 1_000_000)
    try:
        link.hello(watchdog_us=1_000_000)
        seq = link.hold(100, 0.6)
        fault = link.expect(Fault)
        assert (fault.code, fault.detail) == (255, "watchdog reset")  # type: ignore[attr-defined]
        link.send(Cmd(seq, 100, True))  # no session any more: ignored
        s = link.poll(1)
        assert not s.status & Status.ENABLED and s.cmd_seq == 0
        assert link.hello().version == PROTOCOL_VERSION  # a new session: served again
        link.send(Cmd(seq + 1, 0, True))
        assert link.poll(2).status & Status.ENABLED
    finally:
        link.close()
        proc.terminate()
        proc.communicate(timeout=10)


# -- version 2: box-timed streaming (docs/protocol.md, section 7) ------------------------------

STREAM_US = 1000


@pytest.fixture
def stream(link: RawLink) -> Iterator[RawLink]:
    """A version 2 session, drained; the stream off at the end."""
    link.send(Stream(0))
    link.drain()
    assert link.hello(PROTOCOL_STREAM).version == PROTOCOL_STREAM
    yield link
    link.send(Stream(0))


def ticks(link: RawLink, n: int) -> list[Tick]:
    return [link.expect(Tick) for _ in range(n)]  # type: ignore[misc]


def no_tick(link: RawLink) -> bool:
    """No TICK arrives within 0.2 s (after those already on their way are drained)."""
    link.drain()
    return no_frame(link, Tick, 0.2)


def test_v2_box_negotiates_version_2_and_still_serves_version_1(link: RawLink) -> None:
    link.send(Stream(0))
    assert link.hello(PROTOCOL_STREAM).version == PROTOCOL_STREAM
    assert link.hello(PROTOCOL_VERSION).version == PROTOCOL_VERSION
    link.send(Stream(STREAM_US))  # ignored in a version 1 session
    assert no_tick(link)
    link.send(Cmd(3, 0, True))
    s = link.poll(77)
    assert s.seq == 77 and s.cmd_seq == 3 and s.status & Status.ENABLED


def consecutive(got: list[Tick], period_us: int) -> None:
    """Each TICK one more in the box's count, its latch instant exactly one period later."""
    for a, b in itertools.pairwise(got):
        assert (b.seq - a.seq) & 0xFFFF == 1
        assert (b.t_us - a.t_us) & 0xFFFFFFFF == period_us


@pytest.mark.parametrize("period_us", [STREAM_US, 2_501])
def test_ticks_count_by_one_and_their_clock_steps_by_exactly_one_period(
        stream: RawLink, period_us: int) -> None:
    sent = time.monotonic()
    stream.send(Stream(period_us))
    got = ticks(stream, 300 if period_us == STREAM_US else 60)
    came = time.monotonic()
    assert got[0].seq == 0
    consecutive(got, period_us)
    # the box's clock runs at wall rate: the last latch lies within the time it took to come
    assert (got[-1].t_us - got[0].t_us) / 1e6 <= 1.01 * (came - sent)


def test_a_stream_restarted_counts_from_0_again(stream: RawLink) -> None:
    stream.send(Stream(STREAM_US))
    assert ticks(stream, 20)[-1].seq == 19
    stream.send(Stream(2 * STREAM_US))
    # the first stream's TICKs already on their way arrive first (as many as this host
    # stalled periods); the restarted count is the first seq 0 (the old one is past 19)
    old = 0
    while (first := ticks(stream, 1)[0]).seq != 0:
        assert first.seq >= 20 and old < 5000, "the stream did not restart"
        old += 1
    consecutive([first, *ticks(stream, 5)], 2 * STREAM_US)


def test_an_unsupported_period_leaves_a_running_stream_as_it_was(stream: RawLink) -> None:
    stream.send(Stream(STREAM_US))
    ticks(stream, 5)
    stream.send(Stream(99))
    fault = stream.expect(Fault)
    assert FAULT_CODES[fault.code] == "other"  # type: ignore[attr-defined]
    consecutive(ticks(stream, 50), STREAM_US)


def test_a_command_answering_tick_n_is_reported_by_a_later_tick(stream: RawLink) -> None:
    stream.send(Stream(STREAM_US))
    n = ticks(stream, 5)[-1].seq
    stream.send(Cmd(n, 0, True))
    later = [t for t in ticks(stream, 200) if t.cmd_seq == n]
    assert later and later[0].status & Status.ENABLED
    assert all(t.cmd_seq == n for t in ticks(stream, 5))  # held: no newer CMD was sent


def test_a_late_command_is_obeyed_when_it_arrives(stream: RawLink) -> None:
    """CMD n sent after TICKs n+1.. were latched: those report the older cmd_seq, the ones
    latched after its arrival report n, and the box obeys it (zero-order hold)."""
    stream.hello(PROTOCOL_STREAM, 3 * WATCHDOG_US)  # a VM's stall must not trip it here
    stream.send(Stream(STREAM_US))
    stream.send(Cmd(1, 0, False))
    n = ticks(stream, 5)[-1].seq
    time.sleep(0.02)  # 20 periods late
    stream.send(Cmd(n, 0, True))
    got = ticks(stream, 80)
    assert got[0].seq == (n + 1) & 0xFFFF  # latched before CMD n was sent:
    assert got[0].cmd_seq == 1 and not got[0].status & Status.ENABLED  # the old command held
    first = next(i for i, t in enumerate(got) if t.cmd_seq == n)
    assert first >= 15  # about 20 periods late (a few of them in flight)
    assert all(t.cmd_seq == n and t.status & Status.ENABLED for t in got[first:])


def test_polls_are_answered_while_streaming(stream: RawLink) -> None:
    stream.send(Stream(STREAM_US))
    ticks(stream, 3)
    assert stream.poll(4242).seq == 4242
    ticks(stream, 3)


@pytest.mark.parametrize("stop", ["STREAM 0", "HELLO"])
def test_stream_0_and_hello_stop_the_stream(stream: RawLink, stop: str) -> None:
    stream.send(Stream(STREAM_US))
    ticks(stream, 3)
    stream.send(Stream(0) if stop == "STREAM 0" else Hello(PROTOCOL_STREAM, WATCHDOG_US))
    assert no_tick(stream)


@pytest.mark.parametrize("period_us", [50, 1_000_001])
def test_an_unsupported_stream_period_is_refused_with_a_fault(stream: RawLink,
                                                              period_us: int) -> None:
    stream.send(Stream(period_us))
    fault = stream.expect(Fault)
    assert FAULT_CODES[fault.code] == "other"  # type: ignore[attr-defined]
    assert no_tick(stream)


def test_a_refused_stream_latches_nothing(stream: RawLink) -> None:
    """The FAULT answering a bad period is a refusal: no flag set, commands obeyed (issue 25
    item 4)."""
    stream.send(Cmd(1, 0, True))
    stream.send(Stream(50))
    assert FAULT_CODES[stream.expect(Fault).code] == "other"  # type: ignore[attr-defined]
    stream.send(Cmd(2, 0, True))
    s = stream.poll(1)
    assert s.status & (Status.FAULT | Status.ENABLED) == Status.ENABLED and s.cmd_seq == 2


def test_a_stream_faster_than_the_line_loses_no_tick_unreported(box: Box,
                                                               stream: RawLink) -> None:
    """Rule 8's stream the line cannot carry (issue 25 item 6): STREAM(100) is accepted;
    every TICK the host does not get is one the box reported dropping (FAULT 255 "tx
    overflow: N frames lost"), none torn or silent. The report goes out once the transmit
    queue has room, which a stream that keeps it full may not leave: after STREAM(0) the case
    reads on until the box has accounted for every gap (PATIENCE s at most). The emulators'
    line carries their ``--baud``, 1 Mbit/s (about 4 300 of the 10 000 TICKs a second), so
    there TICKs are lost, and reported; QEMU's UART sends at once."""
    stream.send(Stream(100))
    seqs: list[int] = []
    reported = torn = 0  # torn: frames the test's own line damaged (a pty under load)

    def read() -> None:
        nonlocal reported, torn
        stream.chunks += stream.deframer.feed(stream.ser.read(max(1, stream.ser.in_waiting)))
        for chunk in stream.chunks:
            try:
                frame = decode(chunk)
            except ProtocolError:
                torn += 1  # one TICK each
                continue
            if isinstance(frame, Tick):
                seqs.append(frame.seq)
            elif isinstance(frame, Fault) and frame.detail.startswith("tx overflow"):
                reported = max(reported, int(re.search(r"(\d+) frames", frame.detail)[1]))
        stream.chunks.clear()

    def lost() -> int:
        return sum(b - a - 1 for a, b in itertools.pairwise(seqs))

    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        read()
    stream.send(Stream(0))
    deadline = time.monotonic() + PATIENCE
    while lost() > reported + torn and time.monotonic() < deadline:
        read()
    assert len(seqs) > 100 and seqs[0] == 0
    assert lost() <= reported + torn
    if box.kind in ("python", "c"):  # the line rate is in force: the box drops, and says so
        assert lost() > 0 and reported > 0
        # N counts lost frames, not the report's own retries while the queue stays full (it
        # was ~4x the gaps so); the slack is the TICKs dropped after the last one received
        assert reported <= 2 * (lost() + torn) + 100


STALL = 0.5
"""How long the overdue-TICK case stops the box's process (s): five watchdog periods."""


def test_overdue_ticks_after_a_stalled_main_loop_are_all_sent_on_the_grid(
        box: Box, stream: RawLink) -> None:
    """Rule 8's overdue TICKs (issue 25 item 5): the box's process stopped for many periods
    (SIGSTOP, then SIGCONT: its clock runs on), the box sends every TICK it owes, oldest
    first, each with its own ``seq`` and ``t_us = T_n`` (none skipped, repeated or re-timed),
    late (a burst after the stall, not lost samples); their data are latched at ``T_n`` or
    later, never earlier: each TICK latched after the watchdog's deadline, which passed during
    the stall, carries the trip."""
    if box.proc is None:
        pytest.skip("stops the box's process: an emulator's or QEMU's")
    period = 5000
    stream.send(Cmd(1, 0, True))
    armed = stream.poll(1)  # the CMD came before this POLL: the box's last_cmd_time <= t_us
    assert armed.status & Status.ENABLED
    stream.send(Stream(period))
    got = [stream.expect(Tick)]
    came = [time.monotonic()]
    os.kill(box.proc.pid, signal.SIGSTOP)
    try:
        time.sleep(STALL)
    finally:
        os.kill(box.proc.pid, signal.SIGCONT)
    while (got[-1].t_us - got[0].t_us) & 0xFFFFFFFF < (STALL + 0.1) * 1e6:
        got.append(stream.expect(Tick))  # type: ignore[arg-type]
        came.append(time.monotonic())
    assert got[0].seq == 0
    consecutive(got, period)
    offsets = [a - ((t.t_us - got[0].t_us) & 0xFFFFFFFF) / 1e6 for a, t in zip(came, got,
                                                                          strict=True)]
    assert max(offsets) - min(offsets) >= STALL / 2  # samples came late, in a burst
    deadline = WATCHDOG_US + 100  # one internal sample period after the watchdog's W
    tripped = [t for t in got if (t.t_us - armed.t_us) & 0xFFFFFFFF > deadline]
    assert tripped and all(t.status & (Status.WATCHDOG | Status.ENABLED) == Status.WATCHDOG
                           for t in tripped)


def test_ticks_do_not_feed_the_watchdog_and_carry_its_trip(stream: RawLink) -> None:
    stream.send(Stream(STREAM_US))
    stream.send(Cmd(1, 0, True))
    assert any(t.status & Status.ENABLED for t in ticks(stream, 50))
    time.sleep(3 * WATCHDOG_US / 1e6)  # TICKs flow, no CMD
    stream.drain()
    t = stream.expect(Tick)
    assert t.status & Status.WATCHDOG and not t.status & Status.ENABLED  # type: ignore[attr-defined]


# -- version 3: zeroing the encoders (docs/protocol.md section 8) -------------------------------

@pytest.fixture(scope="module")
def zeroing(box: Box) -> Iterator[Box]:
    """A box whose zero the version 3 cases move: the emulators' own process (the shared box's
    origin stays where the other cases expect it), else the shared box (:func:`zlink` sets
    the QEMU box's zero back after each case)."""
    if box.kind not in ("python", "c"):
        yield box
        return
    proc, port = start_emulator(*(["--firmware", "c"] if box.kind == "c" else []))
    own = Box(box.kind, RawLink(port, 1_000_000))
    yield own
    release(own.link, proc)


@pytest.fixture
def zlink(zeroing: Box) -> Iterator[RawLink]:
    """A version 3 session on :func:`zeroing`'s box, disabled. The QEMU box is zeroed at
    counters 0 at the end: its positions are its counters again, as the other cases expect."""
    link = zeroing.link
    link.drain()
    assert link.hello(PROTOCOL_ZERO).version == PROTOCOL_ZERO
    yield link
    link.send(Cmd(0xFFFF, 0, False))
    if zeroing.kind == "qemu":
        zeroing.stim(0, 0)
        link.hello(PROTOCOL_ZERO)
        link.send(Zero(0))
        link.expect(Zeroed)


def displace(box: Box, link: RawLink, seq: int = 1) -> SampleFrame:
    """Carts at rest away from the box's zero (QEMU: its counters set; the emulators: cart 1
    pushed, then left to stop; a real box: where it is), disabled; their sample."""
    if box.kind == "qemu":
        box.stim(box.counters[0] + 1234, box.counters[1] - 4321)
    elif box.kind != "rig":
        info = link.hello(PROTOCOL_ZERO)
        link.hold(round(1.0 / info.newtons_per_count), 0.2)
        link.send(Cmd(1, 0, False))
    last = link.poll(seq)
    deadline = time.monotonic() + 10 * PATIENCE
    while time.monotonic() < deadline:  # the plant's friction stops the cart
        time.sleep(0.1)
        s = link.poll(seq)
        if (s.enc1, s.enc2) == (last.enc1, last.enc2):
            break
        last = s
    if box.kind in ("python", "c", "qemu"):
        assert (last.enc1, last.enc2) != (0, 0)
    return last


def test_v3_box_negotiates_version_3_and_still_serves_versions_1_and_2(link: RawLink) -> None:
    assert link.hello(PROTOCOL_ZERO).version == PROTOCOL_ZERO
    assert link.hello(PROTOCOL_STREAM).version == PROTOCOL_STREAM
    assert link.hello(PROTOCOL_VERSION).version == PROTOCOL_VERSION
    link.send(Hello(PROTOCOL_ZERO + 1, WATCHDOG_US))
    assert link.expect(Fault).detail.endswith("rig 1/2/3")  # type: ignore[attr-defined]


def test_zero_answers_the_positions_before_and_samples_count_from_there(zeroing: Box,
                                                                         zlink: RawLink) -> None:
    """Rules 12 and 13: both encoders zeroed together, ZEROED carries the counts taken off;
    later samples count from there, across a HELLO of any version."""
    at = displace(zeroing, zlink)
    zlink.send(Zero(0x1207))
    z = zlink.expect(Zeroed)
    assert (z.seq, z.result, z.enc1, z.enc2) == (0x1207, 0, at.enc1, at.enc2)  # type: ignore[attr-defined]
    assert (zlink.poll(2).enc1, zlink.poll(3).enc2) == (0, 0)
    for version in (PROTOCOL_VERSION, PROTOCOL_STREAM, PROTOCOL_ZERO):
        zlink.hello(version)
        s = zlink.poll(4)
        assert (s.enc1, s.enc2) == (0, 0)
    if zeroing.kind == "qemu":  # both count on from the zero, each by its own counter
        zeroing.stim(zeroing.counters[0] + 100, zeroing.counters[1] - 7)
        s = zlink.poll(5)
        assert (s.enc1, s.enc2) == (100, -7)


def test_zero_is_refused_while_enabled_and_changes_nothing(zeroing: Box,
                                                           zlink: RawLink) -> None:
    at = displace(zeroing, zlink)
    zlink.send(Cmd(31, 0, True))
    assert zlink.poll(6).status & Status.ENABLED
    zlink.send(Zero(8))
    z = zlink.expect(Zeroed)
    assert (z.seq, z.result, z.enc1, z.enc2) == (8, 1, at.enc1, at.enc2)  # type: ignore[attr-defined]
    s = zlink.poll(7)
    assert (s.enc1, s.enc2, s.cmd_seq) == (at.enc1, at.enc2, 31) and s.status & Status.ENABLED


def test_zero_is_ignored_outside_a_version_3_session(zeroing: Box, zlink: RawLink) -> None:
    """Like STREAM outside version 2: no answer, positions unchanged; so is a corrupted ZERO
    in a version 3 session."""
    at = displace(zeroing, zlink)
    for version in (PROTOCOL_VERSION, PROTOCOL_STREAM):
        zlink.hello(version)
        zlink.send(Zero(9))
        with pytest.raises(pytest.fail.Exception):
            zlink.expect(Zeroed, timeout=0.3)
    zlink.hello(PROTOCOL_ZERO)
    zlink.send(Zero(10), flip=3)  # one byte of the frame altered
    with pytest.raises(pytest.fail.Exception):
        zlink.expect(Zeroed, timeout=0.3)
    s = zlink.poll(8)
    assert (s.enc1, s.enc2) == (at.enc1, at.enc2)


def test_zero_does_not_feed_the_watchdog_and_works_while_latched(zlink: RawLink) -> None:
    zlink.send(Cmd(41, 0, True))
    deadline = time.monotonic() + 3 * WATCHDOG_US / 1e6
    while time.monotonic() < deadline:  # ZEROs only (refused: enabled), no CMD
        zlink.send(Zero(11))
        time.sleep(0.01)
    s = zlink.poll(9)
    assert s.status & Status.WATCHDOG and not s.status & Status.ENABLED
    zlink.drain()
    zlink.send(Zero(12))
    z = zlink.expect(Zeroed)
    assert (z.seq, z.result) == (12, 0)  # type: ignore[attr-defined]
    assert zlink.poll(10).status & Status.WATCHDOG  # the latch is left as it was


@pytest.fixture
def own_scales(link: RawLink) -> Iterator[Info]:
    """The box's INFO in a version 3 session; its own encoder scales stored back at the end."""
    own = link.hello(PROTOCOL_ZERO)
    yield own
    link.hello(PROTOCOL_ZERO)
    link.send(Scales(own.counts_per_m1, own.counts_per_m2))
    back = link.expect(Info)
    assert (back.counts_per_m1, back.counts_per_m2) == (  # type: ignore[attr-defined]
        own.counts_per_m1, own.counts_per_m2)


def test_scales_are_answered_by_info_and_kept_across_hellos(link: RawLink,
                                                            own_scales: Info) -> None:
    """Rule 14: INFO reports the stored scales at once and in every later session, whatever
    its version; the rest of INFO is the box's own."""
    want = Scales.of(230_000.5, 0.0)
    link.send(want)
    got = link.expect(Info)
    assert got == own_scales._replace(counts_per_m1=want.counts_per_m1, counts_per_m2=0.0)
    for version in (PROTOCOL_VERSION, PROTOCOL_STREAM, PROTOCOL_ZERO):
        info = link.hello(version)
        assert (info.counts_per_m1, info.counts_per_m2) == tuple(want)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -226_000.0, 999.0, 1.01e9])
def test_a_bad_scale_is_refused_with_a_fault_and_nothing_is_stored(
        link: RawLink, own_scales: Info, bad: float) -> None:
    link.send(Scales(230_000.0, bad))
    fault = link.expect(Fault)
    assert (fault.code, fault.detail) == (255, "scales refused")  # type: ignore[attr-defined]
    info = link.expect(Info)
    assert (info.counts_per_m1, info.counts_per_m2) == (  # type: ignore[attr-defined]
        own_scales.counts_per_m1, own_scales.counts_per_m2)
    assert not link.poll(1).status & Status.FAULT  # a report: nothing latched


def test_scales_are_ignored_outside_a_version_3_session(link: RawLink, own_scales: Info) -> None:
    for version in (PROTOCOL_VERSION, PROTOCOL_STREAM):
        link.hello(version)
        link.send(Scales(230_000.0, 230_000.0))
        with pytest.raises(pytest.fail.Exception):
            link.expect(Info, timeout=0.3)
    assert link.hello(PROTOCOL_ZERO).counts_per_m1 == own_scales.counts_per_m1
