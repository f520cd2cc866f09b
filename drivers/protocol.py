"""Serial wire protocol of the interface box, versions 1 to 3 (``docs/protocol.md``): pure
encode/decode. Version 2 adds STREAM (host -> rig) and TICK (rig -> host, box-timed samples);
version 3 adds ZERO (host -> rig) and its answer ZEROED (the encoders' zeroing), and SCALES
(host -> rig, answered by INFO: the encoder scales stored in the box).

A frame on the wire is ``COBS(type | payload | crc16) 0x00``; ``crc16`` is CRC-16/CCITT-FALSE
(``binascii.crc_hqx(type | payload, 0xFFFF)``, little-endian); every field is little-endian.
Malformed input raises a :class:`~ecp210.errors.ProtocolError` subclass, nothing else.
"""

from __future__ import annotations

import binascii
import math
import struct
from typing import NamedTuple

from cobs import cobs

from ecp210.errors import ProtocolError

PROTOCOL_VERSION = 1
"""The polled protocol (v1): what the host asks for unless it streams."""
PROTOCOL_STREAM = 2
"""Version 2: v1 plus box-timed streaming (STREAM, TICK); a v2 box also serves v1."""
PROTOCOL_ZERO = 3
"""Version 3: v2 plus zeroing the encoders (ZERO, ZEROED) and storing the encoder scales
(SCALES); a v3 box also serves v1 and v2."""
STREAM_PERIOD_US = (100, 1_000_000)
"""Stream periods a v2 box accepts (µs, inclusive); 0 stops the stream."""
WATCHDOG_MIN_US = 1000
"""The shortest watchdog period a box runs (µs): a HELLO asking for less (not 0) gets this."""
COUNTS_MAX = 0x7FFF
"""Largest magnitude of a force command in DAC counts (an int16 on both wires)."""
BAUD = 1_000_000
"""The serial line's rate (bit/s, 8N1) unless configured: the host driver's ``baudrate`` and
the emulated box's ``--baud`` (``docs/protocol.md`` section 3)."""
DELIMITER = b"\x00"
MAX_FRAME = 64
"""Longest encoded frame (bytes, without the delimiter); longer runs are garbage."""
NAME_LEN = 16
DETAIL_LEN = 32


def clip_counts(force_limit: float, newtons_per_count: float) -> int:
    """A box's clip ``N_max`` (``docs/protocol.md`` section 2, rule 3): ``min(32767,
    floor(force_limit / newtons_per_count · (1 + 2⁻²⁰)))`` in binary64 of the two float32
    values INFO reports (the factor absorbs their rounding, so a ratio that is a whole number
    gives it on every box); 0 for an uncalibrated ``newtons_per_count`` of 0."""
    f32 = struct.Struct("<f")
    limit = f32.unpack(f32.pack(force_limit))[0]
    npc = f32.unpack(f32.pack(newtons_per_count))[0]
    if not npc > 0.0:
        return 0
    return min(COUNTS_MAX, math.floor(limit / npc * (1.0 + 2.0**-20)))
STATUS_BITS = 0x3F
"""The status bits a SAMPLE may set (0-5); bits 6-7 are reserved: a SAMPLE setting them is
malformed."""


class FramingError(ProtocolError):
    """Not valid COBS, empty, or too long."""


class CrcError(ProtocolError):
    """The CRC does not match the frame's bytes."""


class FrameError(ProtocolError):
    """Valid CRC but an unknown type or a wrong length for the type."""


class Hello(NamedTuple):
    """Host -> rig: start a session; the rig disables and answers INFO."""

    version: int
    watchdog_us: int
    """Requested watchdog period (µs); 0 = the rig's default."""
    TYPE = 0x01
    FMT = struct.Struct("<HI")


class Cmd(NamedTuple):
    """Host -> rig: force command, feeds the watchdog; ``enable = 0`` also re-arms after a trip."""

    seq: int
    counts: int
    """Force in DAC counts (int16), positive pushes cart 1 towards positive x."""
    enable: bool
    TYPE = 0x02
    FMT = struct.Struct("<HhB")


class Poll(NamedTuple):
    """Host -> rig: latch the encoders now and answer SAMPLE."""

    seq: int
    TYPE = 0x03
    FMT = struct.Struct("<H")


class Stream(NamedTuple):
    """Host -> rig (v2): stream TICKs every ``period_us`` µs on the box's timer; 0 stops."""

    period_us: int
    TYPE = 0x04
    FMT = struct.Struct("<I")


class Zero(NamedTuple):
    """Host -> rig (v3): take both encoders' counts now as their zero; answered by ZEROED."""

    seq: int
    """Chosen by the host, echoed in ZEROED."""
    TYPE = 0x05
    FMT = struct.Struct("<H")


class Scales(NamedTuple):
    """Host -> rig (v3): the encoder scales INFO reports from now on (counts/m, each 0 or
    :data:`SCALES_RANGE`); answered by INFO (after FAULT(255) when refused)."""

    counts_per_m1: float
    counts_per_m2: float
    TYPE = 0x06
    FMT = struct.Struct("<ff")

    @classmethod
    def of(cls, counts_per_m1: float, counts_per_m2: float) -> Scales:
        """The SCALES of these values as the wire carries them (rounded to float32), so an
        INFO that reports them equals it."""
        return cls(*cls.FMT.unpack(cls.FMT.pack(counts_per_m1, counts_per_m2)))


SCALES_RANGE = (1e3, 1e9)
"""Encoder scales a v3 box stores (counts/m; 0 = not calibrated); both exact in float32."""


def scales_ok(counts_per_m1: float, counts_per_m2: float) -> bool:
    """Whether a box stores these SCALES (each 0 or within :data:`SCALES_RANGE`; not NaN)."""
    lo, hi = SCALES_RANGE
    return all(v == 0.0 or lo <= v <= hi for v in (counts_per_m1, counts_per_m2))


class Info(NamedTuple):
    """Rig -> host: answer to HELLO. A scale of 0 means "not calibrated in the box"."""

    version: int
    counts_per_m1: float
    counts_per_m2: float
    newtons_per_count: float
    force_limit: float
    watchdog_us: int
    name: str
    TYPE = 0x81
    FMT = struct.Struct(f"<HffffI{NAME_LEN}s")


class SampleFrame(NamedTuple):
    """Rig -> host: answer to POLL, encoders latched when the POLL arrived."""

    seq: int
    """The POLL's seq, echoed."""
    cmd_seq: int
    """Seq of the last valid CMD."""
    t_us: int
    """Rig clock (µs, uint32, wraps)."""
    enc1: int
    enc2: int
    status: int
    """Status bits 0-7 (``ecp210.drivers.base.Status``)."""
    TYPE = 0x82
    FMT = struct.Struct("<HHIiiB")


class Tick(NamedTuple("_Tick", list(SampleFrame.__annotations__.items()))):
    """Rig -> host (v2): a sample sent unasked on the box's timer, with the fields and layout of
    :class:`SampleFrame`, except that ``seq`` is the box's own sample counter (uint16, +1 per
    stream period) and ``t_us`` the latch instant (exactly one stream period apart)."""

    TYPE = 0x84
    FMT = SampleFrame.FMT


class Fault(NamedTuple):
    """Rig -> host: the rig latched a fault (or rejected the HELLO); 0 N until re-armed."""

    code: int
    detail: str
    TYPE = 0x83
    FMT = struct.Struct("<B")


class Zeroed(NamedTuple):
    """Rig -> host (v3): the answer to ZERO. ``result`` 0: both encoders were zeroed together
    and ``enc1``, ``enc2`` are the counts taken off (the positions just before); otherwise the
    ZERO was refused (:data:`ZERO_RESULTS`) and they are the positions, unchanged."""

    seq: int
    """The ZERO's seq, echoed."""
    result: int
    enc1: int
    enc2: int
    TYPE = 0x85
    FMT = struct.Struct("<HBii")


ZERO_RESULTS = {0: "zeroed", 1: "refused: amplifier enabled"}
"""ZEROED results -> what they mean."""

FAULT_CODES = {1: "version", 2: "estop", 3: "amplifier", 4: "limit", 5: "encoder", 255: "other"}
"""FAULT codes -> names."""

Frame = Hello | Cmd | Poll | Stream | Zero | Scales | Info | SampleFrame | Tick | Fault | Zeroed
FRAMES: dict[int, type] = {f.TYPE: f for f in (Hello, Cmd, Poll, Stream, Zero, Scales, Info,
                                               SampleFrame, Tick, Fault, Zeroed)}


def _text(raw: bytes) -> str:
    return raw.rstrip(b"\x00").decode("utf-8", "replace")


def payload(frame: Frame) -> bytes:
    """``type | fields`` of a frame, before the CRC."""
    t = frame.TYPE
    if t == Info.TYPE:
        f = frame
        name = f.name.encode("utf-8")[:NAME_LEN]
        return bytes((t,)) + Info.FMT.pack(f.version, f.counts_per_m1, f.counts_per_m2,
                                           f.newtons_per_count, f.force_limit,
                                           f.watchdog_us, name)
    if t == Fault.TYPE:
        return bytes((t, frame.code)) + frame.detail.encode("utf-8")[:DETAIL_LEN]
    if t == Cmd.TYPE:
        return bytes((t,)) + Cmd.FMT.pack(frame.seq, frame.counts, 1 if frame.enable else 0)
    return bytes((t,)) + frame.FMT.pack(*frame)


def encode(frame: Frame) -> bytes:
    """The bytes on the wire, delimiter included."""
    body = payload(frame)
    body += (binascii.crc_hqx(body, 0xFFFF)).to_bytes(2, "little")
    return cobs.encode(body) + DELIMITER


def decode(chunk: bytes) -> Frame:
    """One frame from the bytes between two delimiters."""
    if not chunk:
        raise FramingError("empty frame")
    if len(chunk) > MAX_FRAME:
        raise FramingError(f"frame of {len(chunk)} bytes is longer than {MAX_FRAME}")
    try:
        body = cobs.decode(chunk)
    except cobs.DecodeError as exc:
        raise FramingError(f"bad COBS: {exc}") from None
    if len(body) < 3:
        raise FramingError(f"frame of {len(body)} bytes is shorter than type + CRC")
    data, crc = body[:-2], int.from_bytes(body[-2:], "little")
    if binascii.crc_hqx(data, 0xFFFF) != crc:
        raise CrcError(f"CRC mismatch on a {len(data)}-byte frame")
    cls = FRAMES.get(data[0])
    if cls is None:
        raise FrameError(f"unknown frame type 0x{data[0]:02x}")
    fields = data[1:]
    if cls is Fault:
        if not 1 <= len(fields) <= 1 + DETAIL_LEN:
            raise FrameError(f"FAULT frame with {len(fields)} payload bytes")
        return Fault(fields[0], _text(fields[1:]))
    if len(fields) != cls.FMT.size:
        raise FrameError(f"{cls.__name__} frame with {len(fields)} payload bytes, "
                         f"expected {cls.FMT.size}")
    values = cls.FMT.unpack(fields)
    if cls is Info:
        return Info(*values[:-1], _text(values[-1]))
    if cls is Cmd:
        if values[2] & ~1:
            raise FrameError(f"CMD flags 0x{values[2]:02x}: only bit 0 (enable) is defined")
        return Cmd(values[0], values[1], bool(values[2]))
    if (cls is SampleFrame or cls is Tick) and values[-1] & ~STATUS_BITS:
        name = "SAMPLE" if cls is SampleFrame else "TICK"
        raise FrameError(f"{name} status 0x{values[-1]:02x}: bits 6-7 are reserved")
    return cls(*values)


class Deframer:
    """Splits a byte stream at delimiters; resynchronises after garbage or overlong runs."""

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[bytes]:
        """The non-empty chunks (delimiters removed) that ``data`` completes. An overlong run
        comes out cut to ``MAX_FRAME + 1`` bytes, so :func:`decode` reports it."""
        out = []
        buf = self._buf
        *parts, tail = data.split(DELIMITER)
        for part in parts:
            buf += part[:MAX_FRAME + 1]
            if buf:
                out.append(bytes(buf[:MAX_FRAME + 1]))
                buf.clear()
        buf += tail[:MAX_FRAME + 1]
        del buf[MAX_FRAME + 1:]
        return out


class Unwrap:
    """Extends a wrapping unsigned counter (rig time) to a never-decreasing integer.

    A value less than half the counter's range ahead of the last one (modulo the range) is
    later, across a wrap if need be; any other value is *older* than the last: out of order,
    ``None``, and the last value is kept. So the host must read more often than every half
    range (the 24-bit CAN clock: 8.4 s; it reads every tick).
    """

    def __init__(self, bits: int) -> None:
        self._mod = 1 << bits
        self._last: int | None = None

    def __call__(self, value: int) -> int | None:
        """The unwrapped value, or None if ``value`` is older than the last one."""
        if self._last is None:
            self._last = value
            return value
        step = (value - self._last) % self._mod
        if step >= self._mod >> 1:
            return None
        self._last += step
        return self._last
