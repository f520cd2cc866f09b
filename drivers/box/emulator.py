"""Rig emulator: the SIL plant behind the wire protocols, in real time.

:class:`SerialEmulator` serves ``docs/protocol.md`` on the master side of a pseudo-terminal pair
or on a TCP listener (the host opens :attr:`SerialEmulator.port`);
:class:`ecp210.drivers.box.can_emulator.CanEmulator` serves the DBC over python-can or slcan.
Both drive :class:`~ecp210.drivers.box.firmware.Firmware` on the wall clock, and apply the
:class:`Faults` injected for testing the host. The serial box speaks versions 1 and 2: after a
STREAM it sends TICK frames unasked on its own timer.
"""

from __future__ import annotations

import dataclasses
import heapq
import random
import threading
import time
from dataclasses import dataclass
from typing import Any

from ecp210.drivers.base import RigInfo
from ecp210.drivers.box.emulator_line import PtyLine, TcpLine
from ecp210.drivers.box.firmware import FAULT_LIMIT, FAULT_OTHER, Firmware
from ecp210.drivers.protocol import (
    BAUD,
    DELIMITER,
    PROTOCOL_STREAM,
    PROTOCOL_VERSION,
    PROTOCOL_ZERO,
    STREAM_PERIOD_US,
    Cmd,
    CrcError,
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
from ecp210.errors import ProtocolError
from ecp210.settings import Settings, integer, nonneg, param, real
from ecp210.sim.settings import PlantSettings

TICK = 1e-3
"""The emulator's plant/watchdog update period when no frame arrives (s)."""
FAULT_TEXT = {FAULT_LIMIT: "limit switch active", FAULT_OTHER: "watchdog reset"}
"""The detail of a FAULT the box raises on its own (the C box's text)."""


@dataclass(frozen=True)
class Faults(Settings):
    """Faults injected by the emulator (all off by default)."""

    drop: float = param(0.0, real(0.0, 1.0, hi_open=True),
                        "probability that a frame (either direction) is lost")
    corrupt: float = param(0.0, real(0.0, 1.0, hi_open=True),
                           "probability that a byte (either direction) is replaced by another")
    latency: float = param(0.0, nonneg(), "extra delay before each reply", "s")
    disconnect_after: float = param(0.0, nonneg(), "close the line this long after the host's "
                                    "first command (0 = never)", "s")
    stall: float = param(0.0, nonneg(), "freeze (read nothing, answer nothing) for this long "
                         "...", "s")
    stall_at: float = param(1.0, nonneg(), "... this long after the start", "s")
    estop_at: float = param(0.0, nonneg(), "press the emergency stop this long after the "
                            "host's first handshake (0 = never): 0 N, ESTOP|FAULT latched, a "
                            "FAULT frame", "s")
    hang_at: float = param(0.0, nonneg(), "the box's main loop hangs this long after the "
                           "host's first handshake (0 = never): its hardware watchdog resets "
                           "it (0 N, no session, a FAULT(255) frame)", "s")
    seed: int = param(0, integer(0), "seed of the fault generator")


@dataclass
class EmulatorStats:
    """What the emulator saw and did."""

    frames: int = 0
    crc_errors: int = 0
    protocol_errors: int = 0
    dropped: int = 0
    corrupted: int = 0
    polls: int = 0
    ticks: int = 0
    """TICK frames the box's stream timer produced (v2), before the injected drops."""
    commands: int = 0
    ignored: int = 0
    """Commands ignored because no HELLO with a supported version opened a session."""
    watchdog_trips: int = 0
    rig_faults: int = 0
    """Faults the rig raised itself (the injected emergency stop)."""
    tx_dropped: int = 0
    """Serial frames the box's transmit queue could not take (each dropped whole and
    reported: FAULT 255 "tx overflow: N frames lost"), since its power-up or last reset."""
    disconnected: bool = False

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class FaultInjector:
    """Drops frames and corrupts bytes with the configured probabilities (seeded)."""

    def __init__(self, faults: Faults, stats: EmulatorStats) -> None:
        self.faults = faults
        self.stats = stats
        self.rng = random.Random(faults.seed)

    def drop(self) -> bool:
        if self.faults.drop and self.rng.random() < self.faults.drop:
            self.stats.dropped += 1
            return True
        return False

    def corrupt(self, data: bytes) -> bytes:
        p = self.faults.corrupt
        if not p:
            return data
        rng = self.rng
        out = bytearray(data)
        for i in range(len(out)):
            if rng.random() < p:
                out[i] ^= rng.randrange(1, 256)
                self.stats.corrupted += 1
        return bytes(out)


class EmulatorBase:
    """Wall clock, firmware, faults, delayed replies, the stream timer (v2) and the serve loop;
    subclasses do the wire."""

    versions: tuple[int, ...] = (PROTOCOL_VERSION,)
    """Protocol versions a HELLO may ask for."""

    def __init__(self, plant: PlantSettings, *, watchdog: float = 0.010,
                 faults: Faults | None = None, name: str = "emulator",
                 calibrated: bool = True, trace: list[tuple[float, int]] | None = None,
                 model: type[Firmware] = Firmware) -> None:
        self.firmware = model(plant, watchdog=watchdog,
                              protocol=PROTOCOL_VERSION, name=name, calibrated=calibrated,
                              trace=trace)
        self.faults = faults if faults is not None else Faults()
        self.stats = EmulatorStats()
        self.inject = FaultInjector(self.faults, self.stats)
        self._stop = threading.Event()
        self._outbox: list[tuple[float, int, Any]] = []
        self._n_out = 0
        self._t0 = time.monotonic()
        self.session_start: float | None = None
        """Rig time of the first HELLO that opened a session."""
        self.first_command: float | None = None
        """Rig time of the first command obeyed (the injected disconnect counts from it)."""
        self._session = False
        """A HELLO with a supported version opened a session (the wire's part of the box)."""
        self.stream_us = 0
        """Stream period in force (µs; 0: not streaming)."""
        self._next_us = 0
        self._tick_seq = 0

    def now(self) -> float:
        """Rig time (s) since the emulator started."""
        return time.monotonic() - self._t0

    def stop(self) -> None:
        """Ask :meth:`serve` to return (thread safe)."""
        self._stop.set()

    def reply(self, item: Any, at: float | None = None) -> None:
        """Queue an outgoing frame the box sends at rig time ``at`` (default now), to go on
        the wire after the configured latency."""
        self._n_out += 1
        heapq.heappush(self._outbox, ((self.now() if at is None else at) + self.faults.latency,
                                      self._n_out, item))

    def release(self, now: float) -> None:
        """Put every queued frame due by rig time ``now`` on the wire, oldest first."""
        outbox = self._outbox
        while outbox and outbox[0][0] <= now:
            due, _, item = heapq.heappop(outbox)
            self.transmit(item, due)

    def serve(self, duration: float | None = None) -> EmulatorStats:
        """Run until :meth:`stop`, ``duration`` s, or the injected disconnect."""
        f = self.faults
        stalled = f.stall == 0.0
        estop = f.estop_at > 0.0
        hang = f.hang_at > 0.0
        try:
            while not self._stop.is_set():
                now = self.now()
                if duration is not None and now >= duration:
                    break
                if f.disconnect_after and self.first_command is not None \
                        and now >= self.first_command + f.disconnect_after:
                    self.stats.disconnected = True
                    break
                if not stalled and now >= f.stall_at:
                    time.sleep(f.stall)
                    stalled = True
                    continue
                if estop and self.session_start is not None \
                        and now >= self.session_start + f.estop_at:
                    estop = False
                    self.press_estop(now)
                if hang and self.session_start is not None \
                        and now >= self.session_start + f.hang_at:
                    hang = False
                    self.firmware.hang(now)
                self.run_stream(now)
                self.periodic(now)
                self.release(now)
                wait = TICK if not self._outbox else min(TICK, self._outbox[0][0] - now)
                if self.stream_us:
                    wait = min(wait, self._next_us * 1e-6 - now)
                self.receive(max(wait, 0.0))
                self.advance(self.now())
        finally:
            self.stats.watchdog_trips = self.firmware.trips
            self.stats.rig_faults = self.firmware.rig_faults
            self.close()
        return self.stats

    def press_estop(self, now: float) -> None:
        """The emergency stop pressed (and released) at rig time ``now``: the box's work up to
        then, 0 N, FAULT | ESTOP latched, one FAULT(2) frame."""
        self.advance(now)
        self.firmware.rig_fault(now, 2)
        self.send_fault(2, "emergency stop pressed")

    def open_session(self, version: int, now: float) -> bool:
        """A HELLO at rig time ``now``: whether its protocol version opens a session."""
        ok = version in self.versions
        if ok and self.session_start is None:
            self.session_start = now
        self.firmware.protocol = version if ok else PROTOCOL_VERSION
        self.stream_us = 0  # every HELLO stops a stream
        return ok

    def advance(self, now: float) -> None:
        """The box's own work up to rig time ``now`` (plant, limit input, watchdog), before
        every frame it handles: a fault it latched on its own sends its FAULT frame first."""
        fw = self.firmware
        fw.advance(now)
        while fw.raised:
            code = fw.raised.pop(0)
            if code == FAULT_OTHER:  # the hardware watchdog reset the box
                self.restart()
            self.send_fault(code, FAULT_TEXT[code])

    def restart(self) -> None:
        """The wire's part of the box after its hardware watchdog reset it: no session, no
        stream."""
        self._session = False
        self.stream_us = 0
        self.firmware.protocol = PROTOCOL_VERSION

    def run_stream(self, now: float) -> None:
        """Every TICK whose latch instant is due by rig time ``now``, oldest first: none is
        skipped (``docs/protocol.md`` section 7, rule 8)."""
        while self.stream_us and not self.firmware.hung and self._next_us <= round(now * 1e6):
            self.stream_tick()

    def start_stream(self, period_us: int, now: float) -> None:
        """A STREAM of a v2 session: the first latch one period from now (0 stops)."""
        self.stream_us = period_us
        self._next_us = round(now * 1e6) + period_us
        self._tick_seq = 0

    def stream_tick(self) -> None:
        """The stream timer fired: latch encoders and status (at the grid instant, or now if
        the emulator runs it late), queue a TICK stamped with the grid instant, and set the timer
        one period on."""
        t_us = self._next_us
        self._next_us += self.stream_us
        fw = self.firmware
        self.advance(t_us * 1e-6)
        enc1, enc2, status = fw.sample(t_us * 1e-6)
        self.stats.ticks += 1
        self.send_tick(self._tick_seq, fw.cmd_seq, t_us, enc1, enc2, status)
        self._tick_seq = (self._tick_seq + 1) & 0xFFFF

    def send_tick(self, seq: int, cmd_seq: int, t_us: int, enc1: int, enc2: int,
                  status: int) -> None:
        """Queue the stream's sample ``seq`` latched at rig time ``t_us`` (µs), sent then."""
        self.reply(Tick(seq, cmd_seq, t_us & 0xFFFFFFFF, enc1, enc2, status), t_us * 1e-6)

    def periodic(self, now: float) -> None:
        """Called on every pass of :meth:`serve`: what the box sends on its own timers besides
        the stream (CAN: the heartbeat)."""

    def command(self, now: float, seq: int, counts: int, enable: bool) -> None:
        """Hand a command of an open session to the firmware at rig time ``now``."""
        self.stats.commands += 1
        if self.first_command is None:
            self.first_command = now
        self.firmware.command(now, seq, counts, enable)

    def zero(self, now: float, seq: int) -> Zeroed | None:
        """A ZERO at rig time ``now``: the answer, or None outside a version 3 session (it is
        ignored there, as STREAM outside a version 2 one)."""
        if not self._session or self.firmware.protocol < PROTOCOL_ZERO:
            self.stats.ignored += 1
            return None
        done, enc1, enc2 = self.firmware.zero_encoders(now)
        return Zeroed(seq, 0 if done else 1, enc1, enc2)

    def scales(self, now: float, counts_per_m1: float, counts_per_m2: float) -> None:
        """A SCALES at rig time ``now``: outside a version 3 session ignored; else stored (a
        refusal sends FAULT(255) first) and answered by INFO."""
        fw = self.firmware
        if not self._session or fw.protocol < PROTOCOL_ZERO:
            self.stats.ignored += 1
            return
        if not fw.store_scales(counts_per_m1, counts_per_m2):
            self.send_fault(255, "scales refused")
        self.send_info(fw.info())

    def receive(self, timeout: float) -> None:
        """Wait up to ``timeout`` s for incoming data and handle it."""
        raise NotImplementedError

    def send_info(self, info: RigInfo) -> None:
        """Queue the INFO answering a HELLO or a SCALES."""
        raise NotImplementedError

    def transmit(self, item: Any, t: float) -> None:
        """Put one queued reply on the wire at rig time ``t`` (when it was due)."""
        raise NotImplementedError

    def send_fault(self, code: int, detail: str, info: int = 0) -> None:
        """Queue one FAULT frame (``docs/protocol.md``): ``detail`` text on serial, ``info``
        on CAN."""
        raise NotImplementedError

    def close(self) -> None:
        """Release the wire."""


class SerialEmulator(EmulatorBase):
    """The serial protocol on a pseudo-terminal or a TCP listener at ``baud`` bit/s
    (:mod:`ecp210.drivers.box.emulator_line`); the host opens ``serial://`` + :attr:`port`.
    The box queues each frame whole in its transmit queue or drops it: counted, and reported
    by one FAULT(255, "tx overflow: N frames lost") once the queue has room (the firmware's
    ``serial_link_report``)."""

    versions = (PROTOCOL_VERSION, PROTOCOL_STREAM, PROTOCOL_ZERO)

    def __init__(self, plant: PlantSettings, *, listen: str | None = None,
                 baud: int | str = BAUD, **kwargs: Any) -> None:
        line = PtyLine(baud) if listen is None else TcpLine.from_url(listen, baud)  # refused
        try:  # before the box is built (its plant loads the compiled kernels: a second or so)
            super().__init__(plant, **kwargs)
        except BaseException:
            line.close()
            raise
        self.line = line
        """The wire: a pseudo-terminal, or with ``listen`` (``tcp://HOST:PORT``) a TCP
        listener the host reaches as ``serial://socket://HOST:PORT``."""
        self.port = self.line.port
        self._deframer = Deframer()
        self._tx_reported = 0
        """``stats.tx_dropped`` when the last overflow report went out."""

    @property
    def url(self) -> str:
        """What to pass to ``ecp210 run --driver``."""
        return f"serial://{self.port}"

    def receive(self, timeout: float) -> None:
        """The bytes the line has shifted out go to the host; then wait for the host's, up to
        ``timeout`` s or until the line's queue is due to have drained."""
        line = self.line
        now = self.now()
        line.pump(now)
        data = line.recv(min(timeout, line.drained_in(now)))
        if data:
            self.feed(self.inject.corrupt(data), self.now())

    def feed(self, data: bytes, now: float) -> None:
        """Bytes that arrived at rig time ``now``."""
        for chunk in self._deframer.feed(data):
            self.handle(chunk, now)

    def handle(self, chunk: bytes, now: float) -> None:
        """One received chunk at rig time ``now``: decode, obey, answer (nothing while the box
        hangs), after every TICK due by then (as the CAN emulators and the C box do)."""
        self.run_stream(now)
        self.advance(now)
        if self.firmware.hung:
            return
        try:
            frame = decode(chunk)
        except CrcError:
            self.stats.crc_errors += 1
            return
        except ProtocolError:
            self.stats.protocol_errors += 1
            return
        if (isinstance(frame, Stream) and PROTOCOL_STREAM not in self.versions) or (
                isinstance(frame, Zero | Scales) and PROTOCOL_ZERO not in self.versions):
            self.stats.protocol_errors += 1  # an older box knows no such frame type
            return
        self.stats.frames += 1
        if self.inject.drop():
            return
        fw = self.firmware
        if isinstance(frame, Poll):
            self.stats.polls += 1
            enc1, enc2, status = fw.sample(now)
            self.reply(SampleFrame(frame.seq, fw.cmd_seq, round(now * 1e6) & 0xFFFFFFFF,
                                   enc1, enc2, status))
        elif isinstance(frame, Cmd):
            if not self._session:
                self.stats.ignored += 1
                return
            self.command(now, frame.seq, frame.counts, frame.enable)
        elif isinstance(frame, Stream):
            if not self._session or fw.protocol < PROTOCOL_STREAM:
                self.stats.ignored += 1
            elif frame.period_us and not (STREAM_PERIOD_US[0] <= frame.period_us
                                          <= STREAM_PERIOD_US[1]):
                self.send_fault(255, f"stream period {frame.period_us} us unsupported")
            else:
                self.start_stream(frame.period_us, now)
        elif isinstance(frame, Zero):
            if (answer := self.zero(now, frame.seq)) is not None:
                self.reply(answer)
        elif isinstance(frame, Scales):
            self.scales(now, frame.counts_per_m1, frame.counts_per_m2)
        elif isinstance(frame, Hello):
            self._session = self.open_session(frame.version, now)
            if not self._session:
                self.send_fault(1, f"version {frame.version} refused; rig "
                                f"{'/'.join(map(str, self.versions))}")
            self.send_info(fw.hello(now, frame.watchdog_us / 1e6))
        else:
            self.stats.protocol_errors += 1  # a rig-to-host frame sent to the rig

    def send_info(self, info: RigInfo) -> None:
        self.reply(Info(info.protocol, info.counts_per_m1, info.counts_per_m2,
                        info.newtons_per_count, info.force_limit, round(info.watchdog * 1e6),
                        info.name))

    def send_fault(self, code: int, detail: str, info: int = 0) -> None:
        self.reply(Fault(code, detail))

    def reply(self, item: Any, at: float | None = None) -> None:
        """Queue a frame in the box's transmit queue at rig time ``at`` (default now), whole
        or not at all: one that does not fit is dropped and counted (:meth:`advance` reports
        it)."""
        data = DELIMITER + encode(item)
        t = self.now() if at is None else at
        if len(data) > self.tx_room(t):
            self.stats.tx_dropped += 1
        else:
            super().reply(data, t)

    def tx_room(self, t: float) -> int:
        """Bytes the box's transmit queue can take at rig time ``t``: the line's room once
        the frames due by then are on it, less those still waiting out the injected
        latency."""
        self.release(t)
        return self.line.room(t) - sum(len(item) for _, _, item in self._outbox)

    def advance(self, now: float) -> None:
        """The box's own work up to rig time ``now``, then, as the firmware's service pass
        ends: frames dropped since the last report -> one FAULT(255, "tx overflow: N frames
        lost"), N the count since power-up (once the queue has room: a report that did not
        fit is tried again, and not counted)."""
        super().advance(now)
        dropped = self.stats.tx_dropped
        if dropped != self._tx_reported:
            self.reply(Fault(FAULT_OTHER, f"tx overflow: {dropped} frames lost"), now)
            if self.stats.tx_dropped == dropped:  # it went out
                self._tx_reported = dropped
            else:  # it did not fit: tried again at the next pass, and not a lost frame of N
                self.stats.tx_dropped = dropped

    def restart(self) -> None:
        """No session, no stream, and the transmit queue's count from 0."""
        super().restart()
        self.stats.tx_dropped = self._tx_reported = 0

    def transmit(self, item: bytes, t: float) -> None:
        self.write(item, t)

    def write(self, data: bytes, t: float) -> None:
        """Put bytes on the line at rig time ``t``, unless the injected faults drop or alter
        them."""
        if self.inject.drop():
            return
        self.line.send(self.inject.corrupt(data), t)

    def close(self) -> None:
        self.line.close()
