"""The host's session with the interface box (``docs/protocol.md``), one for every wire that
carries the protocol's frames (``serial://``, ``can://``), as Klipper's ``serialhdl`` serves
its UART and CAN links with one session.

:class:`BoxSession` holds what a session is, whatever the wire: the HELLO retries and the
version fault of the handshake (section 3), the POLL/SAMPLE sequence match and the CMD_LOST
check of a polled read, the CMD sequence numbers, the STREAM start and stop and the box-timed
samples (:class:`~ecp210.drivers.boxstream.BoxStream`, section 7). A wire is a *frame
transport*: it opens and closes its link (:meth:`BoxSession._connect`,
:meth:`BoxSession._disconnect`), sends the host's frames (:meth:`BoxSession._send`: the
``ecp210.drivers.protocol`` tuples HELLO, POLL, CMD, STREAM) and returns the box's frames as
those tuples (:meth:`BoxSession._receive`: INFO, SAMPLE, TICK, FAULT), counting what it cannot
decode itself. The serial line moves the tuples as COBS frames; the CAN bus as the DBC's
messages (a SAMPLE is a SAMPLE + STATUS pair, INFO four messages).

Stream mode answers each sample with at most one CMD: a read that finds no new sample (the
host stalled, or the box's samples stopped) repeats the last sample to the loop, and the command
the loop then writes is not sent -- the box holds the force it has, its watchdog watches the
silence -- but counted (``stats.cmd_repeats``; the run's log and summary say how many:
:meth:`~ecp210.drivers.base.DriverBase.notes`). Safety comes first: the 0 N with the amplifier
disabled (``close``, ``rearm``) is always sent, and so is a 0 N while the box holds another
force (the end of a run, a safety trip); a repeated 0 N while it holds 0 N is dropped
uncounted, as it changes nothing.
"""

from __future__ import annotations

import contextlib
import time
from abc import abstractmethod
from typing import ClassVar

from ecp210.drivers import protocol
from ecp210.drivers.base import DriverBase, RawSample, RigInfo, Status
from ecp210.drivers.boxstream import BoxStream, TickFields
from ecp210.drivers.settings import DriverSettings
from ecp210.errors import DriverError, DriverInitializationError

HANDSHAKE_TRIES = 3
"""How many times a HELLO (ZERO, SCALES) is sent at open, each waiting ``[driver]
open_timeout`` for the answer."""


def rig_info(frame: protocol.Info) -> RigInfo:
    """What an INFO frame reports, in the host's units (the watchdog in s)."""
    return RigInfo(frame.version, frame.counts_per_m1, frame.counts_per_m2,
                   frame.newtons_per_count, frame.force_limit, frame.watchdog_us / 1e6,
                   frame.name)


class BoxSession(DriverBase, BoxStream):
    """A session with the box over a frame transport; see the module docstring. A wire
    subclass sets :attr:`clock_bits` and implements the transport methods."""

    calibrates = True
    clock_bits: ClassVar[int] = 32
    """Width of the box's clock on this wire (bits; it wraps)."""

    def __init__(self, url: str, settings: DriverSettings | None = None, period: float = 1e-3,
                 *, stream: bool = False) -> None:
        super().__init__(url, settings, period)
        self.stream = stream
        s = self.settings
        self.version = (protocol.PROTOCOL_ZERO if s.zero_on_open or s.store_scales else
                        protocol.PROTOCOL_STREAM if stream else protocol.PROTOCOL_VERSION)
        """The protocol version asked for in HELLO: 3 to zero the encoders or store their
        scales, else 2 to stream, else 1."""
        self.clocks = ("hardware", "realtime") if stream else ("realtime",)
        self._poll_seq = 0
        self._cmd_seq = 0
        self._answered = -1
        """Stream mode: the box's seq of the last sample a CMD answered."""
        self._held = 0
        """Stream mode: the force (DAC counts) of the last CMD sent."""
        self._rx_ns = 0
        """When the transport received the frame it returned last (monotonic ns)."""
        self._time = protocol.Unwrap(self.clock_bits)
        self._stream_init()

    # -- the transport (a wire subclass) -----------------------------------------------------

    @abstractmethod
    def _connect(self) -> None:
        """Open the link (DriverInitializationError, naming it, if it cannot be opened)."""

    @abstractmethod
    def _send(self, frame: protocol.Frame) -> bool:
        """Send one host frame; False when the link's buffer is full (DriverError when the
        link is gone)."""

    @abstractmethod
    def _receive(self, deadline: float) -> protocol.Frame | None:
        """The box's next frame, None at ``deadline`` (monotonic s; one look when it has
        passed); sets ``_rx_ns``; counts (``note_error``) what the wire cannot decode."""

    @abstractmethod
    def _disconnect(self) -> None:
        """Release the link (never raises; safe when it is not open)."""

    @property
    @abstractmethod
    def connected(self) -> bool:
        """The link is open."""

    @abstractmethod
    def _where(self) -> tuple[str, str]:
        """Where the box is (``"/dev/ttyUSB0"``, ``"virtual channel rig"``) and what to check
        when it does not answer (a question), for the handshake's errors."""

    # -- the session --------------------------------------------------------------------------

    def _open_internal(self) -> RigInfo:
        self._connect()
        try:
            info = self._handshake()
            if self.settings.store_scales:
                info = self._store_scales()
            if self.settings.zero_on_open:
                self._zero()
            if self.stream:
                self._send(protocol.Stream(round(self.period * 1e6)))
        except BaseException:
            self._close_internal()
            raise
        return info

    def _handshake(self) -> RigInfo:
        """HELLO, up to :data:`HANDSHAKE_TRIES` times, until INFO of our version comes."""
        version = self.version
        hello = protocol.Hello(version, round(self.settings.watchdog * 1e6))
        echoes = 0
        for _ in range(HANDSHAKE_TRIES):
            self._send(hello)
            deadline = time.monotonic() + self.settings.open_timeout
            while (frame := self._receive(deadline)) is not None:
                if isinstance(frame, protocol.Fault):
                    self._note_fault(frame)
                    if protocol.FAULT_CODES.get(frame.code) == "version":
                        hint = ("; it cannot zero its encoders or store their scales: set "
                                "[driver] zero_on_open and store_scales = false"
                                if version == protocol.PROTOCOL_ZERO else
                                "; it cannot stream: use stream=0 to poll it (protocol 1)"
                                if self.stream else "")
                        raise DriverInitializationError(
                            f"{self.url}: rig rejected protocol version {version}: "
                            f"{frame.detail}{hint}")
                elif isinstance(frame, protocol.Info):
                    if frame.version != version:
                        raise DriverInitializationError(
                            f"{self.url}: protocol version mismatch: rig speaks "
                            f"{frame.version}, host speaks {version}")
                    return rig_info(frame)
                elif isinstance(frame, protocol.Hello):
                    echoes += 1
        where, check = self._where()
        if echoes:
            raise DriverInitializationError(
                f"{self.url}: no box answering on {where}: only the host's own {echoes} "
                "HELLOs came back (a loopback such as loop://, not a rig)")
        raise DriverInitializationError(
            f"{self.url}: no INFO from the rig on {where} after {HANDSHAKE_TRIES} HELLOs "
            f"({self.settings.open_timeout:g} s each); {check}")

    def _store_scales(self) -> RigInfo:
        """SCALES with the configured encoder scales (section 8), up to
        :data:`HANDSHAKE_TRIES` times, until an INFO reports them: the box's scales from now
        on. An INFO with others (a refusal, a garbled frame) is tried again, then refused."""
        want = protocol.Scales.of(self.settings.counts_per_m1, self.settings.counts_per_m2)
        got = None
        for _ in range(HANDSHAKE_TRIES):
            self._send(want)
            deadline = time.monotonic() + self.settings.open_timeout
            while (frame := self._receive(deadline)) is not None:
                if not isinstance(frame, protocol.Info):
                    self._other(frame)
                    continue
                got = (frame.counts_per_m1, frame.counts_per_m2)
                if got == tuple(want):
                    return rig_info(frame)
                break
        said = f"it reports {got[0]:g}, {got[1]:g}" if got else "no INFO came"
        raise DriverInitializationError(
            f"{self.url}: rig did not store the encoder scales {want[0]:g}, {want[1]:g} "
            f"counts/m ([driver] store_scales) after {HANDSHAKE_TRIES} SCALES: {said}")

    def _zero(self) -> None:
        """ZERO (section 8), up to :data:`HANDSHAKE_TRIES` times, until its ZEROED comes: both
        encoders count from here (:attr:`zeroed` = the counts taken off). Right after the
        HELLO the box is disabled, so a refusal is a box out of spec: one line naming it."""
        for seq in range(1, HANDSHAKE_TRIES + 1):
            self._send(protocol.Zero(seq))
            deadline = time.monotonic() + self.settings.open_timeout
            while (frame := self._receive(deadline)) is not None:
                if not isinstance(frame, protocol.Zeroed) or frame.seq & 0xFF != seq:
                    self._other(frame)  # CAN's ZEROED carries the seq's low byte
                    continue
                if frame.result:
                    why = protocol.ZERO_RESULTS.get(frame.result, f"result {frame.result}")
                    raise DriverInitializationError(
                        f"{self.url}: rig did not zero its encoders: {why}")
                self.zeroed = (frame.enc1, frame.enc2)
                return
        raise DriverInitializationError(
            f"{self.url}: no ZEROED from the rig after {HANDSHAKE_TRIES} ZEROs "
            f"({self.settings.open_timeout:g} s each), though it accepted protocol {self.version}")

    def _read_internal(self, timeout: float) -> RawSample | None:
        if self.stream:
            return self._read_stream(timeout)
        self._poll_seq += 1
        want = self._poll_seq & 0xFFFF
        deadline = time.monotonic() + timeout
        if not self._send(protocol.Poll(want)):
            self.note_error("write")
        while (frame := self._receive(deadline)) is not None:
            if isinstance(frame, protocol.SampleFrame):
                if frame.seq != want:
                    self.note_error("gap")  # a late answer to an earlier POLL
                    continue
                t_us = self._time(frame.t_us)
                if t_us is None:  # older than the last sample: out of order, not fresh
                    self.note_error("gap")
                    return None
                status = frame.status
                if frame.cmd_seq != self._cmd_seq & 0xFFFF:
                    self.note_error("gap")
                    status |= Status.CMD_LOST
                return RawSample(self._poll_seq, t_us * 1e-6, frame.enc1, frame.enc2, status)
            self._other(frame)
        self.note_error("timeout")
        return None

    def _next_frame(self, deadline: float) -> TickFields | None:
        while (frame := self._receive(deadline)) is not None:
            if isinstance(frame, protocol.Tick):
                return (frame.seq, frame.cmd_seq, frame.t_us, frame.enc1, frame.enc2,
                        frame.status, self._rx_ns)
            self._other(frame)
        return None

    def _other(self, frame: protocol.Frame) -> None:
        """A frame that is not the sample awaited: a FAULT is kept, a late INFO ignored, a
        host frame (echoed back) counted."""
        if isinstance(frame, protocol.Fault):
            self._note_fault(frame)
        elif not isinstance(frame, protocol.Info):
            self.note_error("protocol")

    def _note_fault(self, frame: protocol.Fault) -> None:
        self.rig_fault = f"{protocol.FAULT_CODES.get(frame.code, 'other')}: {frame.detail}"

    def _write_internal(self, counts: int, enable: bool) -> None:
        if self.stream:
            if enable and self._answered == self._tick_seq and (counts or not self._held):
                if counts:  # a repeated 0 N, the box holding 0 N already, changes nothing
                    self.stats.cmd_repeats += 1
                return  # its sample has its CMD: never a second one
            self._answered = self._cmd_seq = self._tick_seq
            self._held = counts
        else:
            self._cmd_seq += 1
        if not self._send(protocol.Cmd(self._cmd_seq & 0xFFFF, counts, enable)):
            self.note_error("write")

    def _close_internal(self) -> None:
        if self.stream and self.connected:
            with contextlib.suppress(DriverError):  # the CMD 0 N went out before this
                self._send(protocol.Stream(0))
        self._disconnect()
