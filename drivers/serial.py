"""``serial://PORT?baudrate=…&stream=0|1``: the interface box over a serial line
(``docs/protocol.md``).

``PORT`` is anything pyserial's ``serial_for_url`` opens: a device (``serial:///dev/ttyUSB0``)
or one of its URL handlers (``serial://socket://HOST:PORT`` -- e.g. ``ecp210 emulate serial
--listen tcp://HOST:PORT`` on another machine --, ``serial://rfc2217://HOST:PORT``,
``serial://loop://``). The line options are pyserial's names (:data:`LINE_OPTIONS`:
``baudrate``, ``bytesize``, ``parity``, ``stopbits``, ``rtscts``, ``dsrdtr``, ``exclusive``);
``xonxoff`` is not offered, as software flow control would eat the 0x11/0x13 bytes of the
binary frames. The query is ecp210's: a handler's own options (``?logging=``) cannot be given.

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

pyserial opens and configures the port; on a device or a ``socket://`` the hot path uses the
file descriptor directly (``select`` + ``os.read``/``os.write``, POSIX only); the other handlers
(``loop://``, ``rfc2217://``, ``spy://``...) do more than move bytes, so their bytes go through
pyserial's ``read``/``write`` (polled every :data:`POLL` s).
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import os
import pkgutil
import select
import socket
import stat
import time
import urllib.parse
from typing import Any, ClassVar

import serial
from serial.urlhandler import protocol_socket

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
POLL = 2e-4
"""Read timeout (s) of the handlers without a usable file descriptor (``loop://``...)."""

LINE_OPTIONS: dict[str, tuple[str, Any, str]] = {
    "baudrate": ("1000000", int, "line rate in bit/s (default 1000000)"),
    "bytesize": ("8", int, "data bits: 5, 6, 7 or 8 (default 8)"),
    "parity": ("N", str, "N, E, O, M or S (default N)"),
    "stopbits": ("1", float, "1, 1.5 or 2 (default 1)"),
    "rtscts": ("0", bool, "1 = RTS/CTS hardware flow control (default 0)"),
    "dsrdtr": ("0", bool, "1 = DSR/DTR hardware flow control (default 0)"),
    "exclusive": ("1", bool, "1 = lock the device against other processes (default 1; "
                  "devices only)"),
}
"""pyserial's ``Serial`` keywords a URL may set -> (default, type, help)."""
LINE_CHOICES: dict[str, tuple[Any, ...]] = {
    "bytesize": serial.Serial.BYTESIZES, "parity": serial.Serial.PARITIES,
    "stopbits": serial.Serial.STOPBITS}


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


def check_handler(url: str, port: str) -> None:
    """A one-line DriverConfigError (exit 2) if no pyserial URL handler serves ``port``'s
    scheme (``socket``, ``rfc2217``, ``loop``, ...: the modules ``protocol_NAME`` of
    ``serial.protocol_handler_packages``)."""
    name = port.split("://", 1)[0].lower()
    for package in serial.protocol_handler_packages:
        with contextlib.suppress(ImportError, ValueError):
            if name.isidentifier() and importlib.util.find_spec(f"{package}.protocol_{name}"):
                return
    known = sorted(m.name.removeprefix("protocol_") for m in pkgutil.iter_modules(
        importlib.import_module("serial.urlhandler").__path__) if m.name.startswith("protocol_"))
    raise DriverConfigError(
        f"driver URL {url!r}: pyserial has no {name + '://'!r} handler; expected a device "
        f"(serial:///dev/ttyUSB0) or serial:// + one of {', '.join(k + '://' for k in known)}")


def check_address(url: str, port: str) -> None:
    """A one-line DriverConfigError for a ``socket://`` or ``rfc2217://`` port that is not
    ``HOST:PORT`` with a port number in 1..65535 (pyserial's own message for it is garbled)."""
    name, _, rest = port.partition("://")
    if name.lower() not in ("socket", "rfc2217"):
        return
    try:
        number = urllib.parse.urlsplit(f"//{rest}").port
    except ValueError:
        number = None
    if not number:
        raise DriverConfigError(f"driver URL {url!r}: {port!r}: expected {name}://HOST:PORT "
                                "with PORT a number in 1..65535")


def raw_fd(ser: serial.SerialBase) -> int:
    """The file descriptor to move bytes on directly: a device's or a ``socket://``'s (with
    Nagle's algorithm off: a CMD must not wait for the ACK of the POLL before it); -1 for the
    handlers whose ``read``/``write`` do more (``loop://``, ``rfc2217://``, ``spy://``)."""
    if type(ser) is serial.Serial:
        return ser.fileno()
    if type(ser) is protocol_socket.Serial:
        fd = ser.fileno()
        with socket.fromfd(fd, socket.AF_INET, socket.SOCK_STREAM) as dup:  # same socket
            dup.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return fd
    return -1


class SerialDriver(DriverBase, BoxStream):
    """Host side of the serial protocol; see the module docstring."""

    scheme = "serial"
    url_form = URL_FORMS["serial"]
    options: ClassVar[dict[str, str]] = {
        **{key: text for key, (_, _, text) in LINE_OPTIONS.items()},
        "stream": "1 = the box streams samples on its timer (protocol v2, hardware clock); "
                  "0 = poll every tick (v1, the default: every box serves it)"}

    def __init__(self, url: str, settings: DriverSettings | None = None, period: float = 1e-3,
                 port: str = "", line: dict[str, Any] | None = None,
                 stream: bool = False) -> None:
        super().__init__(url, settings, period)
        self.port = port
        self.line = {key: typ(default) if typ is not bool else default == "1"
                     for key, (default, typ, _) in LINE_OPTIONS.items()} | (line or {})
        """pyserial's keywords for the port (:data:`LINE_OPTIONS`)."""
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
        if "://" in location:
            check_handler(url, location)
            check_address(url, location)
        line = {}
        for key, (default, typ, text) in LINE_OPTIONS.items():
            value = parse_option(url, key, options.get(key, default), typ)
            if typ is str:
                value = str(value).upper()
            if key in LINE_CHOICES and value not in LINE_CHOICES[key]:
                raise DriverConfigError(f"driver URL {url!r}: {key}={options[key]}: allowed: "
                                        f"{text.split(' (default')[0]}")
            line[key] = value
        if line["baudrate"] <= 0:
            raise DriverConfigError(
                f"driver URL {url!r}: baudrate={line['baudrate']}: must be > 0")
        stream = bool(parse_option(url, "stream", options.get("stream", "0"), bool))
        if stream:
            stream_period_us(url, period)
        return cls(url, settings, period, location, line, stream)

    # -- byte level --------------------------------------------------------------------------

    def _send(self, frame: Any) -> bool:
        """Write one frame (with a leading delimiter); False when the port buffer is full."""
        data = DELIMITER + encode(frame)
        try:
            n = os.write(self._fd, data) if self._fd >= 0 else self._ser.write(data)
        except BlockingIOError:
            return False
        except (OSError, serial.SerialException) as exc:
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
            if self._fd < 0:
                data = self._read_handler()
                if data:
                    self._chunks.extend(self._deframer.feed(data))
                continue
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

    def _read_handler(self) -> bytes:
        """What a handler without a file descriptor has (waiting up to :data:`POLL` s)."""
        ser = self._ser
        assert ser is not None
        try:
            data = ser.read(ser.in_waiting or 1)
        except (OSError, serial.SerialException) as exc:
            raise DriverError(f"{self.url}: port {self.port} disconnected ({exc})") from None
        if data:
            self._rx_ns = time.monotonic_ns()
        return data

    # -- DriverBase --------------------------------------------------------------------------

    def _open_internal(self) -> RigInfo:
        device = "://" not in self.port
        if device:
            check_port(self.url, self.port)
        line = self.line if device else {k: v for k, v in self.line.items() if k != "exclusive"}
        try:
            self._ser = serial.serial_for_url(self.port, timeout=0, **line)
        except (serial.SerialException, OSError, ValueError) as exc:
            if device:
                check_port(self.url, self.port, probe=True)
            raise DriverInitializationError(
                f"{self.url}: cannot open port {self.port}: {exc}") from None
        self._fd = raw_fd(self._ser)
        if self._fd < 0:
            self._ser.timeout = POLL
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
        echoes = 0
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
                elif isinstance(frame, HelloFrame):
                    echoes += 1
        if echoes:
            raise DriverInitializationError(
                f"{self.url}: no box answering on {self.port}: only the host's own "
                f"{echoes} HELLOs came back (a loopback such as loop://, not a rig)")
        raise DriverInitializationError(
            f"{self.url}: no INFO from the rig on {self.port} after {HANDSHAKE_TRIES} HELLOs "
            f"({HANDSHAKE_TIMEOUT:g} s each); is the box powered and the line at "
            f"baudrate={self.line['baudrate']}?")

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
