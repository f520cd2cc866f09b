"""``serial://PORT?baudrate=…&stream=0|1``: the interface box over a serial line
(``docs/protocol.md``).

``PORT`` is anything pyserial's ``serial_for_url`` opens: a device (``serial:///dev/ttyUSB0``)
or one of its URL handlers (``serial://socket://HOST:PORT`` -- e.g. ``ecp210 emulate serial
--listen tcp://HOST:PORT`` on another machine --, ``serial://rfc2217://HOST:PORT``,
``serial://loop://``). The line options are pyserial's names (:data:`LINE_OPTIONS`:
``baudrate``, ``bytesize``, ``parity``, ``stopbits``, ``rtscts``, ``dsrdtr``, ``exclusive``);
``xonxoff`` is not offered, as software flow control would eat the 0x11/0x13 bytes of the
binary frames. A handler's own options (:data:`HANDLER_OPTIONS`: ``spy://...?file=PATH``,
``rfc2217://...?ign_set_control``) are passed on to it; anything else is refused.

The session (handshake, sequence numbers, stream; ``ecp210.drivers.boxsession``) is the one
``can://`` has too; this module is its transport: COBS frames on the line.

Polled (``stream=0``, the default, protocol v1): :meth:`read` sends POLL and waits for the
SAMPLE echoing its seq (the encoders are latched when the POLL arrives, so the sample is fresh,
about half a round trip old); :meth:`write` sends CMD and does not wait.

Streamed (``stream=1``, protocol v2, section 7 of the doc): after the handshake the box is sent
STREAM at the control period and sends TICK frames on its own timer; :meth:`read` returns the
newest TICK not returned yet (waiting for one if none is queued; older queued ones are skipped
and, like gaps in the box's counter, counted in ``stats.lost``), and :meth:`write` sends CMD
with the seq of the TICK it answers (at most one per TICK: ``ecp210.drivers.boxsession``), so
the next TICK's ``cmd_seq`` says whether it came in time. The driver offers the hardware
clock (:attr:`clocks`, :meth:`wait_sample`).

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
from urllib.parse import urlencode

import serial
from serial.urlhandler import protocol_socket

from ecp210.drivers import COMMON_OPTIONS, URL_FORMS, parse_option
from ecp210.drivers.boxsession import BoxSession
from ecp210.drivers.boxstream import stream_period_us
from ecp210.drivers.protocol import BAUD, DELIMITER, CrcError, Deframer, Frame, decode, encode
from ecp210.drivers.settings import DriverSettings
from ecp210.errors import DriverConfigError, DriverError, DriverInitializationError, ProtocolError

POLL = 2e-4
"""Read timeout (s) of the handlers without a usable file descriptor (``loop://``...)."""

LINE_OPTIONS: dict[str, tuple[str, Any, str]] = {
    "baudrate": (str(BAUD), int, f"line rate in bit/s (default {BAUD})"),
    "bytesize": ("8", int, "data bits: 5, 6, 7 or 8 (default 8)"),
    "parity": ("N", str, "N, E, O, M or S (default N)"),
    "stopbits": ("1", float, "1, 1.5 or 2 (default 1)"),
    "rtscts": ("0", bool, "1 = RTS/CTS hardware flow control (default 0)"),
    "dsrdtr": ("0", bool, "1 = DSR/DTR hardware flow control (default 0)"),
    "exclusive": ("1", bool, "1 = lock the device against other processes (default 1; "
                  "devices only)"),
}
"""pyserial's ``Serial`` keywords a URL may set -> (default, type, help)."""
HANDLER_OPTIONS: dict[str, dict[str, str]] = {
    "spy": {"file": "spy://: where the hexdump goes (default: stderr, a line per frame)",
            "color": "spy://: colour the hexdump", "raw": "spy://: the bytes only, no hexdump",
            "all": "spy://: also the control lines' calls"},
    "socket": {"logging": "socket://: pyserial's log level (debug, info, warning, error)"},
    "rfc2217": {"logging": "rfc2217://: pyserial's log level (debug, info, warning, error)",
                "ign_set_control": "rfc2217://: do not wait for the server's answers to "
                                   "control settings",
                "poll_modem": "rfc2217://: poll the modem lines"},
}
"""pyserial URL handlers' own query options (pyserial 3.5), passed through to the handler
(rfc2217's ``timeout`` is not: ``timeout`` is ecp210's read timeout)."""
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


class SerialDriver(BoxSession):
    """The box session over a serial line (COBS frames); see the module docstring."""

    scheme = "serial"
    url_form = URL_FORMS["serial"]
    options: ClassVar[dict[str, str]] = {
        **{key: text for key, (_, _, text) in LINE_OPTIONS.items()},
        "stream": "1 = the box streams samples on its timer (protocol v2, hardware clock); "
                  "0 = poll every tick (v1, the default: every box serves it)"}
    clock_bits = 32
    checks_options = True

    def __init__(self, url: str, settings: DriverSettings | None = None, period: float = 1e-3,
                 port: str = "", line: dict[str, Any] | None = None,
                 stream: bool = False) -> None:
        super().__init__(url, settings, period, stream=stream)
        self.port = port
        self.line = {key: typ(default) if typ is not bool else default == "1"
                     for key, (default, typ, _) in LINE_OPTIONS.items()} | (line or {})
        """pyserial's keywords for the port (:data:`LINE_OPTIONS`)."""
        self._ser: serial.Serial | None = None
        self._fd = -1
        self._deframer = Deframer()
        self._chunks: list[bytes] = []

    @classmethod
    def from_url(cls, url: str, location: str, options: dict[str, str], *,
                 settings: DriverSettings, period: float) -> SerialDriver:
        if not location:
            raise DriverConfigError(
                f"driver URL {url!r}: no port; expected {cls.url_form}")
        handler = location.split("://", 1)[0].lower() if "://" in location else ""
        if handler:
            check_handler(url, location)
            check_address(url, location)
        own = HANDLER_OPTIONS.get(handler, {})
        allowed = {*COMMON_OPTIONS, *cls.options, *own}
        if unknown := sorted(set(options) - allowed):
            raise DriverConfigError(
                f"driver URL {url!r}: unknown option {unknown[0]!r}; allowed: "
                f"{', '.join(sorted(allowed))} (expected {cls.url_form})")
        if passed := {key: options[key] for key in own if key in options}:
            location += "?" + urlencode(passed, safe="/")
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

    # -- the transport (BoxSession) ------------------------------------------------------------

    def _send(self, frame: Frame) -> bool:
        """Write one frame (with a leading delimiter); False when the port buffer is full."""
        data = DELIMITER + encode(frame)
        try:
            n = os.write(self._fd, data) if self._fd >= 0 else self._ser.write(data)
        except BlockingIOError:
            return False
        except (OSError, serial.SerialException) as exc:
            raise DriverError(f"{self.url}: port {self.port} disconnected ({exc})") from None
        return n == len(data)

    def _receive(self, deadline: float) -> Frame | None:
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

    def _connect(self) -> None:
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

    @property
    def connected(self) -> bool:
        return self._ser is not None or self._fd >= 0

    def _where(self) -> tuple[str, str]:
        return self.port, (f"is the box powered and the line at "
                           f"baudrate={self.line['baudrate']}?")

    def _disconnect(self) -> None:
        ser, self._ser = self._ser, None
        self._fd = -1
        if ser is not None:
            with contextlib.suppress(OSError, serial.SerialException):
                ser.close()

