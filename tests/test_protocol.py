"""Serial frame codec (docs/protocol.md): round trips, framing, and the decoder under fuzzing."""

from __future__ import annotations

import binascii
import struct

import pytest
from cobs import cobs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ecp210.drivers.protocol import (
    DELIMITER,
    FRAMES,
    MAX_FRAME,
    Cmd,
    CrcError,
    Deframer,
    Fault,
    Hello,
    Info,
    Poll,
    SampleFrame,
    Unwrap,
    decode,
    encode,
)
from ecp210.errors import ProtocolError

u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFF_FFFF)
i16 = st.integers(-0x8000, 0x7FFF)
i32 = st.integers(-0x8000_0000, 0x7FFF_FFFF)
f32 = st.floats(width=32, allow_nan=False)
ascii_text = st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E))

frames = st.one_of(
    st.builds(Hello, u16, u32),
    st.builds(Cmd, u16, i16, st.booleans()),
    st.builds(Poll, u16),
    st.builds(Info, u16, f32, f32, f32, f32, u32, ascii_text.filter(lambda s: len(s) <= 16)),
    st.builds(SampleFrame, u16, u16, u32, i32, i32, u8),
    st.builds(Fault, u8, ascii_text.filter(lambda s: len(s) <= 32)),
)


def crc_ok(chunk: bytes) -> bool:
    body = cobs.decode(chunk)
    return binascii.crc_hqx(body[:-2], 0xFFFF) == int.from_bytes(body[-2:], "little")


def test_crc_is_ccitt_false() -> None:
    """The check value of CRC-16/CCITT-FALSE, as the spec states it."""
    assert binascii.crc_hqx(b"123456789", 0xFFFF) == 0x29B1


def test_layout_of_a_cmd_frame_matches_the_spec() -> None:
    """CMD seq=0x0102 counts=-2 enable: type 0x02, LE fields, CRC LE, COBS, one 0x00 at the end."""
    wire = encode(Cmd(0x0102, -2, True))
    assert wire.endswith(DELIMITER) and DELIMITER not in wire[:-1]
    body = cobs.decode(wire[:-1])
    assert body[:6] == bytes([0x02, 0x02, 0x01, 0xFE, 0xFF, 0x01])
    assert int.from_bytes(body[6:], "little") == binascii.crc_hqx(body[:6], 0xFFFF)


@given(frames)
def test_every_frame_round_trips(frame: object) -> None:
    wire = encode(frame)
    assert wire.count(DELIMITER) == 1 and wire.endswith(DELIMITER)
    assert len(wire) - 1 <= MAX_FRAME
    assert decode(wire[:-1]) == frame


@given(st.lists(frames, min_size=1, max_size=20), st.data())
def test_a_stream_cut_anywhere_yields_the_frames_in_order(fs: list, data: st.DataObject) -> None:
    stream = b"".join(DELIMITER + encode(f) for f in fs)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    d = Deframer()
    chunks = []
    for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True):
        chunks += d.feed(stream[a:b])
    assert [decode(c) for c in chunks] == fs


@given(st.binary(max_size=40), frames)
def test_resynchronises_after_garbage(garbage: bytes, frame: object) -> None:
    d = Deframer()
    chunks = d.feed(garbage + DELIMITER + encode(frame))
    assert chunks and decode(chunks[-1]) == frame


def test_overlong_garbage_is_reported_and_memory_bounded() -> None:
    d = Deframer()
    chunks = d.feed(b"\x01" * 10_000)
    assert chunks == []
    chunks = d.feed(DELIMITER + encode(Poll(7)))
    with pytest.raises(ProtocolError, match="longer"):
        decode(chunks[0])
    assert decode(chunks[1]) == Poll(7)


def check_decoder(chunk: bytes) -> None:
    """decode raises only the protocol error family, and only yields frames with a valid CRC."""
    try:
        frame = decode(chunk)
    except ProtocolError:
        return
    assert crc_ok(chunk)
    assert type(frame) is FRAMES[cobs.decode(chunk)[0]]


def mutated(wire: bytes, flips: list[tuple[int, int]]) -> bytes:
    out = bytearray(wire[:-1])
    for pos, xor in flips:
        out[pos % len(out)] ^= xor
    return bytes(out).replace(DELIMITER, b"\x01")


@given(st.binary(max_size=80))
def test_decoder_on_arbitrary_bytes(chunk: bytes) -> None:
    check_decoder(chunk)


@given(frames, st.lists(st.tuples(st.integers(0, 100), st.integers(1, 255)), min_size=1,
                        max_size=3))
def test_corrupted_frames_are_never_accepted_with_a_wrong_crc(frame: object, flips: list) -> None:
    check_decoder(mutated(encode(frame), flips))


@pytest.mark.slow
@settings(max_examples=10_000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(st.binary(max_size=80),
                 st.builds(mutated, frames.map(encode),
                           st.lists(st.tuples(st.integers(0, 100), st.integers(1, 255)),
                                    min_size=1, max_size=4))))
def test_decoder_fuzz_10k(chunk: bytes) -> None:
    check_decoder(chunk)


@settings(max_examples=300)
@given(st.binary(max_size=300))
def test_deframer_on_arbitrary_bytes(data: bytes) -> None:
    for c in Deframer().feed(data):
        assert DELIMITER not in c and 0 < len(c) <= MAX_FRAME + 1


def test_valid_crc_but_bad_layout_is_a_frame_error() -> None:
    for body in (bytes([0x7F, 1, 2]), bytes([Poll.TYPE, 1, 2, 3]), bytes([Cmd.TYPE]) +
                 struct.pack("<HhB", 1, 0, 0x80)):
        chunk = cobs.encode(body + binascii.crc_hqx(body, 0xFFFF).to_bytes(2, "little"))
        with pytest.raises(ProtocolError) as exc:
            decode(chunk)
        assert not isinstance(exc.value, CrcError)


def test_unwrap_extends_the_rig_clock_across_wraps() -> None:
    u = Unwrap(32)
    ts = [0xFFFF_FFF0, 0xFFFF_FFFF, 0x10, 0x20]
    out = [u(t) for t in ts]
    assert out == sorted(out) and out[2] - out[1] == 0x11
