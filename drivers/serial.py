"""``serial://PORT?baud=…&stream=0|1``: the interface box over a serial line (``docs/protocol.md``).

Polled (``stream=0``, the default, protocol v1): :meth:`read` sends POLL and waits for the
SAMPLE echoing its seq (the encoders are latched when the POLL arrives, so the sample is fresh,
about half a round trip old); :meth:`write` sends CMD and does not wait.

Streamed (``stream=1``, protocol v2, section 7 of the doc): after the handshake the box is sent
STREAM at the control period and sends TICK frames on its own timer; :meth:`read` returns the
newest TICK not returned yet (waiting for one if none is queued; older queued ones are skipped
and, like gaps in the box's counter, counted in ``stats.lost``), and :meth:`write` sends CMD
with the seq of the TICK it answers, so the next TICK's ``cmd_seq`` says whether it came in
time. The driver offers the hardware clock (:attr:`clocks`, :meth:`wait_sample`).

Garbage, bad CRCs, late samples and timeouts are counted in ``stats``; the stream
resynchronises at the next 0x00.

pyserial opens and configures the port; the hot path uses the file descriptor directly
(``select`` + ``os.read``/``os.write``), so POSIX ports only.
"""

from __future__ import annotations

import contextlib
import os
import select
import stat
import time
from typing import Any, ClassVar

import serial

from ecp210.drivers import URL_FORMS, parse_option
from ecp210.drivers.base import DriverBase, RawSample, RigInfo, Status
from ecp210.drivers.boxstream import BoxStream, TickFields, stream_period_us
from ecp210.drivers.protocol import (
    DELIMITER,
    FAULT_CODES,
    PROTOCOL_STREAM,
    PROTOCOL_VERSION,
    CrcError,
    Deframer,
    Fault,
    Info,
    Poll,
    SampleFrame,
    Stream,
    Tick,
    Unwrap,
    decode,
    encode,
)
from ecp210.drivers.protocol import Cmd as CmdFrame
from ecp210.drivers.protocol import Hello as HelloFrame
from ecp210.drivers.settings import DriverSettings
from ecp210.errors import DriverConfigError, DriverError, DriverInitializationError, ProtocolError

HANDSHAKE_TIMEOUT = 0.5
"""Seconds to wait for INFO after each HELLO."""
HANDSHAKE_TRIES = 3


def port_kind(port: str, *, probe: bool = False) -> str:
    """What ``port`` is when it cannot be a serial port (``"a directory"``, ...), else ``""``
    (also when it does not exist: an adapter not plugged in is the rig's problem).

    ``probe`` also opens a character device to ask whether it is a terminal; do that only
    after the real open failed, as opening a port may reset the box behind it.
    """
    try:
        mode = os.stat(port).st_mode
    except OSError:
        return ""
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISREG(mode):
        return "a regular file"
    if not stat.S_ISCHR(mode):
        return "not a character device"
    if not probe:
        return ""
    try:
        fd = os.open(port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except OSError:
        return ""  # busy or not permitted: the open's own error says which
    try:
        return "" if os.isatty(fd) else "a device that is not a terminal"
    finally:
        os.close(fd)


def check_port(url: str, port: str, *, probe: bool = False) -> None:
    """A one-line DriverConfigError (exit 2) if ``port`` cannot be a serial port
    (:func:`port_kind`)."""
    if kind := port_kind(port, probe=probe):
        raise DriverConfigError(f"driver URL {url!r}: port {port} is {kind}; expected a serial "
                                "port such as /dev/ttyUSB0 or /dev/ttyACM0")


class SerialDriver(DriverBase, BoxStream):
    """Host side of the serial protocol; see the module docstring."""

    scheme = "serial"
    url_form = URL_FORMS["serial"]
    options: ClassVar[dict[str, str]] = {
        "baud": "line rate in bit/s (default 1000000)",
        "stream": "1 = the box streams samples on its timer (protocol v2, hardware clock); "
                  "0 = poll every tick (v1, the default: every box serves it)"}

    def __init__(self, url: str, settings: DriverSettings | None = None, period: float = 1e-3,
                 port: str = "", baud: int = 1_000_000, stream: bool = False) -> None:
        super().__init__(url, settings, period)
        self.port = port
        self.baud = baud
        self.stream = stream
        self.version = PROTOCOL_STREAM if stream else PROTOCOL_VERSION
        """The protocol version asked for in HELLO."""
        self.clocks = ("hardware", "realtime") if stream else ("realtime",)
        self._ser: serial.Serial | None = None
        self._fd = -1
        self._deframer = Deframer()
        self._chunks: list[bytes] = []
        self._rx_ns = 0
        """When the bytes of the chunks in ``_chunks`` arrived (monotonic ns)."""
        self._poll_seq = 0
        self._cmd_seq = 0
        self._time = Unwrap(32)
        self._stream_init()

    @classmethod
    def from_url(cls, url: str, location: str, options: dict[str, str], *,
                 settings: DriverSettings, period: float) -> SerialDriver:
        if not location:
            raise DriverConfigError(
                f"driver URL {url!r}: no port; expected {cls.url_form}")
        baud = parse_option(url, "baud", options.get("baud", "1000000"), int)
        if baud <= 0:
            raise DriverConfigError(f"driver URL {url!r}: baud={baud}: must be > 0")
        stream = bool(parse_option(url, "stream", options.get("stream", "0"), bool))
        if stream:
            stream_period_us(url, period)
        return cls(url, settings, period, location, baud, stream)

    # -- byte level --------------------------------------------------------------------------

    def _send(self, frame: Any) -> bool:
        """Write one frame (with a leading delimiter); False when the port buffer is full."""
        data = DELIMITER + encode(frame)
        try:
            n = os.write(self._fd, data)
        except BlockingIOError:
            return False
        except OSError as exc:
            raise DriverError(f"{self.url}: port {self.port} disconnected ({exc})") from None
        return n == len(data)

    def _frames(self, deadline: float) -> Any:
        """The next decoded frame, ``None`` at the deadline; bad frames are counted."""
        while True:
            while self._chunks:
                chunk = self._chunks.pop(0)  # arrived at self._rx_ns
                try:
                    return decode(chunk)
                except CrcError:
                    self.note_error("crc")
                except ProtocolError:
                    self.note_error("protocol")
            left = deadline - time.monotonic()
            if left <= 0.0:
                return None
            try:
                ready, _, _ = select.select((self._fd,), (), (), left)
                if not ready:
                    return None
                data = os.read(self._fd, 4096)
                self._rx_ns = time.monotonic_ns()
            except OSError as exc:
                raise DriverError(f"{self.url}: port {self.port} disconnected ({exc})") from None
            if not data:
                raise DriverError(f"{self.url}: port {self.port} disconnected (end of file)")
            self._chunks.extend(self._deframer.feed(data))

    # -- DriverBase --------------------------------------------------------------------------

    def _open_internal(self) -> RigInfo:
        check_port(self.url, self.port)
        try:
            self._ser = serial.Serial(self.port, self.baud, timeout=0, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            check_port(self.url, self.port, probe=True)
            raise DriverInitializationError(
                f"{self.url}: cannot open port {self.port}: {exc}") from None
        self._fd = self._ser.fileno()
        self._ser.reset_input_buffer()
        try:
            info = self._handshake()
            if self.stream:
                self._send(Stream(round(self.period * 1e6)))
        except BaseException:
            self._close_internal()
            raise
        return RigInfo(info.version, info.counts_per_m1, info.counts_per_m2,
                       info.newtons_per_count, info.force_limit, info.watchdog_us / 1e6,
                       info.name)

    def _handshake(self) -> Info:
        version = self.version
        hello = HelloFrame(version, round(self.settings.watchdog * 1e6))
        for _ in range(HANDSHAKE_TRIES):
            self._send(hello)
            deadline = time.monotonic() + HANDSHAKE_TIMEOUT
            while (frame := self._frames(deadline)) is not None:
                if isinstance(frame, Fault):
                    self._note_fault(frame)
                    if FAULT_CODES.get(frame.code) == "version":
                        hint = ("; it cannot stream: use stream=0 to poll it (protocol 1)"
                                if self.stream else "")
                        raise DriverInitializationError(
                            f"{self.url}: rig rejected protocol version {version}: "
                            f"{frame.detail}{hint}")
                elif isinstance(frame, Info):
                    if frame.version != version:
                        raise DriverInitializationError(
                            f"{self.url}: protocol version mismatch: rig speaks "
                            f"{frame.version}, host speaks {version}")
                    return frame
        raise DriverInitializationError(
            f"{self.url}: no INFO from the rig on {self.port} after {HANDSHAKE_TRIES} HELLOs "
            f"({HANDSHAKE_TIMEOUT:g} s each); is the box powered and the baud rate {self.baud}?")

    def _read_internal(self, timeout: float) -> RawSample | None:
        if self.stream:
            return self._read_stream(timeout)
        self._poll_seq += 1
        want = self._poll_seq & 0xFFFF
        deadline = time.monotonic() + timeout
        if not self._send(Poll(want)):
            self.note_error("write")
        while (frame := self._frames(deadline)) is not None:
            if isinstance(frame, SampleFrame):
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
            if isinstance(frame, Fault):
                self._note_fault(frame)
            elif not isinstance(frame, Info):
                self.note_error("protocol")  # a host-to-rig frame echoed back
        self.note_error("timeout")
        return None

    def _next_frame(self, deadline: float) -> TickFields | None:
        while (frame := self._frames(deadline)) is not None:
            if isinstance(frame, Tick):
                return (frame.seq, frame.cmd_seq, frame.t_us, frame.enc1, frame.enc2,
                        frame.status, self._rx_ns)
            if isinstance(frame, Fault):
                self._note_fault(frame)
            elif not isinstance(frame, Info):
                self.note_error("protocol")
        return None

    def _note_fault(self, frame: Fault) -> None:
        self.rig_fault = f"{FAULT_CODES.get(frame.code, 'other')}: {frame.detail}"

    def _write_internal(self, counts: int, enable: bool) -> None:
        self._cmd_seq = self._tick_seq if self.stream else self._cmd_seq + 1
        if not self._send(CmdFrame(self._cmd_seq & 0xFFFF, counts, enable)):
            self.note_error("write")

    def _close_internal(self) -> None:
        if self.stream and self._fd >= 0:
            with contextlib.suppress(DriverError):  # the box's CMD 0 N went out before this
                self._send(Stream(0))
        ser, self._ser = self._ser, None
        self._fd = -1
        if ser is not None:
            with contextlib.suppress(OSError, serial.SerialException):
                ser.close()
