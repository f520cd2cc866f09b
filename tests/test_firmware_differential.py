"""The C core (``firmware/``, host port) against the Python box model (``drivers/box/firmware.py`` +
``drivers/box/emulator.py``): the same seeded random streams of frames, garbage, time steps, cart
positions and E-stop pulses go into both, and every output byte and the state after every event
must be equal -- versions 1 to 3 of the serial and the CAN wire, the stream timer's TICKs
the ZEROs and SCALES included.

Times advance in even microseconds and every watchdog period is odd, so no event falls exactly
on a watchdog deadline (the model compares float seconds, the box integer µs).
"""

from __future__ import annotations

import binascii
import math
import random
from dataclasses import dataclass, field

import pytest
from cobs import cobs
from firmware_build import build

from ecp210.drivers.box.can_emulator import CanEmulator
from ecp210.drivers.box.cfirmware import CCanEmulator, CFirmware, CSerialEmulator
from ecp210.drivers.box.emulator import SerialEmulator
from ecp210.drivers.box.firmware import Firmware
from ecp210.drivers.canmsg import CanCodec, database
from ecp210.drivers.protocol import (
    DELIMITER,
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
    decode,
    encode,
)
from ecp210.sim.settings import PlantSettings

DEFAULT_WATCHDOG = 0.010001
"""The rig's default watchdog (s), an odd number of µs."""
NAME = "diff-box"


@pytest.fixture(scope="module", autouse=True)
def host_library() -> None:
    build("host")


@dataclass
class Track:
    """Cart positions both plants report (m), and the limit switch both boxes read."""

    x1: float = 0.0
    x2: float = 0.0
    limit: bool = False
    switch: random.Random = field(default_factory=lambda: random.Random(4))
    """When the limit switch changes (its own generator: the streams of events stay as they
    were)."""


@dataclass
class StandInState:
    track: Track
    t: float = 0.0

    @property
    def x1(self) -> float:
        return self.track.x1

    @property
    def x2(self) -> float:
        return self.track.x2


@dataclass
class StandInPlant:
    """Carts that go where the test puts them, whatever the force."""

    state: StandInState
    forces: list[float] = field(default_factory=list)

    def step(self, u: float, dt: float) -> None:
        self.state.t += dt

    def hold(self, force: float, q: float, end: float, ring: object, n: int,
             deadline: float = math.inf) -> tuple[int, bool]:
        """Time alone runs, in steps of ``q`` (as :meth:`ecp210.sim.plant.Plant.hold`)."""
        steps = 0
        while self.state.t + q <= end + 1e-6 * q:
            if self.state.t > deadline:
                return steps, True
            self.step(force, q)
            steps += 1
        return steps, False


def odd_watchdog(rng: random.Random) -> int:
    """0 (the default), an odd period, one just above the 1 ms floor, or one beyond the cap
    (both cap it at 60 s). A request below the floor is raised to an even 1000 µs, which an
    event could meet exactly: the unit tests check that floor."""
    return rng.choice((0, 2 * rng.randint(500, 50_000) + 1, 2 * rng.randint(500, 600) + 1,
                       2 * rng.randint(30_000_000, 2**31 - 1) + 1))


def command_counts(rng: random.Random) -> int:
    return rng.choice((0, rng.randint(-300, 300), rng.randint(-32768, 32767), -32768, 32767,
                       -32767, rng.randint(32000, 32767)))


def stream_period(rng: random.Random) -> int:
    """Stop, a period in range (its ends included), or one outside it."""
    return rng.choice((0, 100, 1_000_000, rng.randint(100, 6_000), rng.randint(100, 6_000),
                       rng.randint(0, 99), 1_000_001, rng.randint(1_000_001, 2**32 - 1)))


def scale(rng: random.Random) -> float:
    """An encoder scale a SCALES carries: in range, 0 (-0 too), at or past the range's ends,
    or not a number at all."""
    return rng.choice((rng.uniform(1e3, 1e9), 226_000.0, 0.0, -0.0, 1e3, 1e9, 999.9,
                       1.001e9, -5e4, math.nan, math.inf))


def serial_event(rng: random.Random) -> bytes:
    """One burst of line bytes: a frame, several, part of one, or garbage."""
    r = rng.random()
    seq = rng.randrange(65536)
    if r < 0.33:
        frame: object = Poll(seq)
    elif r < 0.62:
        frame = Cmd(seq, command_counts(rng), rng.random() < 0.8)
    elif r < 0.68:
        frame = Hello(rng.choice((1, 2, 3)) if rng.random() < 0.85 else rng.randrange(65536),
                      odd_watchdog(rng))
    elif r < 0.71:
        frame = rng.choice((Info(1, 1.0, 2.0, 3.0, 4.0, 5, "x"),
                            SampleFrame(seq, 1, 2, 3, 4, 5), Fault(2, "e"),
                            Tick(seq, 1, 2, 3, 4, 5), Zeroed(seq, 0, 1, 2)))
    elif r < 0.74:
        frame = Stream(stream_period(rng))
    elif r < 0.77:
        frame = Zero(seq)
    elif r < 0.79:
        frame = Scales(scale(rng), scale(rng))
    else:
        return garbage(rng)
    wire = DELIMITER + encode(frame)  # type: ignore[arg-type]
    if rng.random() < 0.1:
        wire += DELIMITER + encode(Poll(rng.randrange(65536)))
    return wire


def garbage(rng: random.Random) -> bytes:
    """Corrupted, mis-sized, mis-flagged, overlong or empty frames, or noise."""
    r = rng.random()
    good = bytearray(DELIMITER + encode(Cmd(rng.randrange(65536), 5, True)))
    if r < 0.3:
        i = rng.randrange(1, len(good) - 1)
        good[i] ^= rng.randrange(1, 256)
        return bytes(good)
    if r < 0.45:
        return bytes(rng.randrange(256) for _ in range(rng.randint(1, 40)))
    if r < 0.55:
        return bytes(rng.randrange(1, 256) for _ in range(rng.randint(60, 140))) + DELIMITER
    if r < 0.65:
        return DELIMITER * rng.randint(1, 3)
    kind = rng.choice((0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x7F, 0x80, 0x84, 0x85, 0xFF))
    body = bytes((kind,)) + bytes(rng.randrange(256) for _ in range(rng.randint(0, 12)))
    if kind == 0x02 and rng.random() < 0.5:  # hand-made bodies with a valid CRC
        body = bytes((2, 1, 0, 5, 0, rng.randrange(2, 256)))  # CMD flags beyond bit 0
    body += binascii.crc_hqx(body, 0xFFFF).to_bytes(2, "little")
    return DELIMITER + cobs.encode(body) + DELIMITER


def step_world(rng: random.Random, track: Track, cpm: float) -> int:
    """Move the carts (each by less than half a 16-bit counter), now and then press or release
    the limit switch, and return the time step."""
    for name in ("x1", "x2"):
        counts = round(getattr(track, name) * cpm) + rng.randint(-20_000, 20_000)
        setattr(track, name, counts / cpm)
    if track.switch.random() < 0.02:
        track.limit = not track.limit
    big = rng.random() < 0.08
    return 2 * rng.randint(0, 40_000 if big else 1_500)


def pair(kind: type, **kwargs: object) -> tuple[object, object, Track]:
    """The Python and the C emulator over one stand-in track (the serial ones' replies put
    on the line at once and collected: :func:`collect`)."""
    plant = PlantSettings()
    track = Track()
    ems = (kind[0](plant, **kwargs), kind[1](plant, **kwargs))  # type: ignore[index]
    for em in ems:
        em.firmware.plant = StandInPlant(StandInState(track))
        em.firmware.at_limit = lambda x1, x2: track.limit  # type: ignore[method-assign]
    return ems[0], ems[1], track


def collect(em: SerialEmulator) -> bytearray:
    """The bytes of every frame the serial emulator ``em`` sends, as it sends them (a frame
    of the Python box, the bytes of the C box): no latency, no line rate."""
    line = bytearray()

    def reply(item: object, at: float | None = None) -> None:
        line.extend(item if isinstance(item, bytes) else DELIMITER + encode(item))

    em.reply = reply  # type: ignore[method-assign]
    return line


def same_state(py: Firmware, c: CFirmware) -> None:
    s = c.box.state()
    assert (s.cmd_seq, s.watchdog_us, s.latched, s.enabled, s.saturated) == (
        py.cmd_seq, round(py.watchdog * 1e6), py.latched, py.enabled, py.saturated)
    assert s.dac * py.newtons_per_count == pytest.approx(py.force, rel=1e-12, abs=1e-15)


def test_the_c_core_matches_the_python_model_on_random_serial_streams() -> None:
    py, c, track = pair((SerialEmulator, CSerialEmulator), watchdog=DEFAULT_WATCHDOG, name=NAME)
    lines = {py: collect(py), c: collect(c)}
    rng = random.Random(2010)
    cpm = py.firmware.encoder.counts_per_m1
    t_us = 0
    frames = wraps = trips = ticks = streamed = 0

    def until(t: float) -> None:
        """Both boxes' stream timers run up to rig time ``t`` (as the serve loop does)."""
        for em in (py, c):
            em.run_stream(t)

    for n in range(12_000):
        t_us += step_world(rng, track, cpm)
        now = t_us * 1e-6
        until(now)
        if rng.random() < 0.01:
            for em in (py, c):
                em.press_estop(now)
        else:
            data = serial_event(rng)
            frames += data.count(DELIMITER)
            cut = rng.randrange(len(data)) if rng.random() < 0.05 else len(data)
            t_us += 2  # the rest of a cut burst arrives later
            for em in (py, c):
                em.feed(data[:cut], now)
            until(t_us * 1e-6)
            for em in (py, c):
                em.feed(data[cut:], t_us * 1e-6)
                em.advance(t_us * 1e-6)  # as the serve loop does between reads
        assert lines[c] == lines[py], f"event {n} at {t_us} µs"
        same_state(py.firmware, c.firmware)
        assert c.stats == py.stats, f"event {n} at {t_us} µs"
        wraps += round(track.x1 * cpm) < 0
        state = c.firmware.box.state()
        trips, ticks = state.trips, state.ticks
        streamed += bool(state.stream_us)
    assert frames >= 10_000 and wraps > 1000 and trips > 50
    limit_faults = lines[c].count(encode(Fault(4, "limit switch active")))
    assert ticks > 5000 and streamed > 1000 and Tick.TYPE in lines[c] and limit_faults > 50
    results = [f.result for f in map(decode, Deframer().feed(bytes(lines[c])))
               if isinstance(f, Zeroed)]
    assert results.count(0) > 50 and results.count(1) > 10  # zeroed, and refused: enabled
    infos = {(f.counts_per_m1, f.counts_per_m2) for f in map(decode, Deframer().feed(
        bytes(lines[c]))) if isinstance(f, Info)}
    assert len(infos) > 10 and lines[c].count(encode(Fault(255, "scales refused"))) > 10


def can_event(rng: random.Random, codec: CanCodec) -> tuple[int, bytes]:
    """One CAN frame: a host message, a malformed or foreign one."""
    r = rng.random()
    seq = rng.randrange(65536)
    if r < 0.35:
        return codec.encode("POLL", {"Seq": seq})
    if r < 0.7:
        fid, data = codec.cmd(seq, command_counts(rng), rng.random() < 0.8)
        if rng.random() < 0.1:
            data = data[:5] + bytes(((data[5] + 1) & 0xFF,))
        elif rng.random() < 0.05:  # reserved flag bits, a valid check byte: invalid
            flags = bytes((data[4] | rng.randrange(1, 128) << 1,))
            data = data[:4] + flags + bytes((binascii.crc_hqx(data[:4] + flags, 0xFFFF) & 0xFF,))
        return fid, data
    if r < 0.8:
        return codec.encode("HELLO", {"Version": rng.choice((1, 2, 2, 2, 3, 3, 9)),
                                      "Watchdog": odd_watchdog(rng)})
    if r < 0.88:
        return codec.encode("STREAM", {"Period": stream_period(rng)})
    if r < 0.9:
        return codec.encode("SCALES", {"CountsPerM1": scale(rng), "CountsPerM2": scale(rng)})
    if r < 0.93:
        fid, data = codec.zero(rng.randrange(65536))
        if rng.random() < 0.2:
            data = data[:2] + bytes(((data[2] + 1) & 0xFF,))
        return fid, data
    fid = rng.choice((*(codec.ids[n] for n in ("CMD", "POLL", "HELLO", "SAMPLE", "INFO",
                                               "STREAM", "TICK", "HEARTBEAT", "ZERO",
                                               "ZEROED", "SCALES")), 0x100, 0x123))
    return fid, bytes(rng.randrange(256) for _ in range(rng.randint(0, 8)))


def test_the_c_core_matches_the_python_model_on_random_can_streams() -> None:
    """Versions 1 to 3 of the CAN wire, the stream timer's TICK pairs and the HEARTBEATs
    included (each box's heartbeat timer served at its instants, as the serve loop would,
    between the stream's)."""
    py, c, track = pair((CanEmulator, CCanEmulator), watchdog=DEFAULT_WATCHDOG, name=NAME)
    sent: dict[object, list[tuple[int, bytes]]] = {py: [], c: []}
    for em in (py, c):
        em.reply = sent[em].append  # type: ignore[method-assign]
        em.wire.send = sent[em].append  # type: ignore[method-assign]  # the heartbeat's way
    codec = CanCodec()
    rng = random.Random(210)
    cpm = py.firmware.encoder.counts_per_m1
    period_us = database().get_message_by_name("HEARTBEAT").cycle_time * 1000
    t_us = beat_us = 0
    ticks = streamed = limit_faults = 0
    beats: list[dict] = []
    zeroed: list[int] = []
    scales: set[bytes] = set()
    for n in range(4_000):
        t_us += step_world(rng, track, cpm)
        now = t_us * 1e-6
        while beat_us <= t_us:
            for em in (py, c):
                em.run_stream(beat_us * 1e-6)
                em.periodic(beat_us * 1e-6)
            beat_us += period_us
        for em in (py, c):
            em.run_stream(now)
        if rng.random() < 0.01:
            for em in (py, c):
                em.press_estop(now)
        else:
            fid, data = can_event(rng, codec)
            for em in (py, c):
                em.handle(fid, data, now)
                em.advance(now)
        assert sent[c] == sent[py], f"event {n} at {t_us} µs"
        ticks += sum(fid == codec.ids["TICK_STATUS"] for fid, _ in sent[c])
        limit_faults += sent[c].count(codec.encode("FAULT", {"Code": 4, "Info": 0}))
        zeroed += [d[1] for f, d in sent[c] if f == codec.ids["ZEROED"]]
        scales |= {d for f, d in sent[c] if f == codec.ids["INFO_ENC"]}
        beats += [codec.decode(f, d)[1] for f, d in sent[c] if f == codec.ids["HEARTBEAT"]]
        for em in (py, c):
            sent[em].clear()
        same_state(py.firmware, c.firmware)
        streamed += bool(c.firmware.box.state().stream_us)
    assert ticks > 2000 and streamed > 500 and limit_faults > 20
    assert zeroed.count(0) > 10 and zeroed.count(1) > 3  # zeroed, and refused: enabled
    assert len(scales) > 2  # the INFO_ENCs of stored SCALES, not only the own ones
    assert c.heartbeats == py.heartbeats == len(beats) == t_us // period_us + 1
    assert {b["Version"] for b in beats} >= {0, 1, 2} and any(b["Streaming"] for b in beats)
    assert any(b["Enabled"] for b in beats) and any(b["Watchdog"] for b in beats)
