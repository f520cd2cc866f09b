"""The emulated box's end of the serial line: a pseudo-terminal or a TCP listener, at a line rate.

:class:`PtyLine` is the master side of a pty pair (the host opens :attr:`PtyLine.port`, a
``/dev/pts/N``); :class:`TcpLine` listens on ``tcp://HOST:PORT`` and serves one host at a
time (the host opens pyserial's ``socket://HOST:PORT``), so the emulated rig can sit on
another machine. Both move raw bytes only: framing, faults and the protocol are the
emulator's (:mod:`ecp210.drivers.box.emulator`).

Both carry the box's bytes as a UART at ``baud`` would (:class:`Line`): the box queues whole
frames in a transmit queue of the board ports' size (:data:`TX_QUEUE` bytes), which the line
shifts out at ``baud`` / 10 bytes a second (8N1) and hands to the pty or socket as each byte
has left; the box checks :meth:`Line.room` before it queues a frame and drops (counts and
reports) one that does not fit, as the firmware does. The line keeps time on the rig clock
the emulator gives it, so a frame the box sends late (the overdue TICKs after a stall of the
emulator's process) is queued at the instant it was due.
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import socket
import tty
from urllib.parse import urlsplit

from ecp210.drivers.protocol import BAUD
from ecp210.errors import ConfigError

LISTEN_FORM = "tcp://HOST:PORT (e.g. tcp://127.0.0.1:5000; port 0: any free port)"
TX_QUEUE = 1023
"""Bytes the box's transmit queue holds: the board ports' 1024-byte ring, one slot kept free
(``firmware/ports/stm32f4/main.c`` ``RING``, ``firmware/ports/teensy4/main.c`` ``TX_RING``)."""
HELD_RETRY = 1e-3
"""How often (s) the line offers held bytes again to a pty or socket that refused them."""
BITS_PER_BYTE = 10
"""Bits a byte takes on the line: 8N1 (a start bit, 8 data bits, a stop bit)."""


def line_rate(baud: int | str) -> int:
    """``baud`` as a line rate (bit/s): a positive integer, else a ConfigError (one line)."""
    try:
        rate = int(baud)
    except ValueError:
        rate = 0
    if rate <= 0:
        raise ConfigError(f"--baud {baud!r}: expected the line rate in bit/s, a positive "
                          f"integer (default {BAUD})")
    return rate


class Line:
    """The box's transmit queue and the line that drains it at ``baud`` bit/s; a subclass
    writes the bytes (:meth:`_write`). Times are the emulator's rig clock (s)."""

    def __init__(self, baud: int | str = BAUD) -> None:
        self.baud = line_rate(baud)
        """The line rate (bit/s)."""
        self._byte_time = BITS_PER_BYTE / self.baud
        self._queue = bytearray()
        """Queued bytes not yet handed to the pty or socket."""
        self._free_at = -math.inf
        """When the line will have shifted out every byte queued so far."""
        self._held = False
        """The pty or socket refused bytes at the last :meth:`pump`: the queue holds them."""

    def room(self, t: float) -> int:
        """Bytes the transmit queue can take at rig time ``t``."""
        return TX_QUEUE - (len(self._queue) if self._held else self._unsent(t))

    def _unsent(self, t: float) -> int:
        """Bytes queued so far that the line has not shifted out by rig time ``t``."""
        busy = self._free_at - t
        return 0 if busy <= 0.0 else math.ceil(busy / self._byte_time - 1e-6)

    def send(self, data: bytes, t: float) -> None:
        """Queue ``data`` at rig time ``t`` (the caller checked :meth:`room`): it leaves
        after what is queued before it, or at ``t`` on an idle line."""
        self._free_at = max(self._free_at, t) + len(data) * self._byte_time
        self._queue += data

    def pump(self, now: float) -> None:
        """Hand the pty or socket every byte shifted out by rig time ``now``. Bytes it cannot
        take (its buffer is full: the host is not reading) stay queued and hold the line
        from ``now``, so the queue fills and the box drops frames, counted and reported."""
        queue = self._queue
        if not queue:
            return
        n = len(queue) - self._unsent(now)
        if n <= 0:
            return
        taken = self._write(queue[:n])
        del queue[:taken]
        self._held = taken < n
        if self._held:
            self._free_at = now + len(queue) * self._byte_time

    def drained_in(self, now: float) -> float:
        """Seconds from rig time ``now`` until every queued byte is on the line (inf: none
        is queued): when :meth:`pump` is next due; while the pty or socket refuses bytes, not
        sooner than :data:`HELD_RETRY` (a host that does not read is not polled in a spin)."""
        if not self._queue:
            return math.inf
        wait = max(self._free_at - now, 0.0)
        return max(wait, HELD_RETRY) if self._held else wait

    def _write(self, data: bytearray) -> int:
        """Hand ``data`` to the pty or socket; returns how many bytes it took."""
        raise NotImplementedError


class PtyLine(Line):
    """A pseudo-terminal pair; the host opens :attr:`port` (``/dev/pts/N``)."""

    def __init__(self, baud: int | str = BAUD) -> None:
        super().__init__(baud)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)
        """What the host passes to pyserial (``serial://`` + this)."""

    def recv(self, timeout: float) -> bytes:
        """Bytes from the host within ``timeout`` s (``b""``: none, or no host has it open)."""
        try:
            ready, _, _ = select.select((self._master,), (), (), timeout)
            return os.read(self._master, 4096) if ready else b""
        except OSError:  # EAGAIN, or EIO: no host has the port open
            return b""

    def _write(self, data: bytearray) -> int:
        """A full pty (EAGAIN: its host does not read, or none has it open -- the line holds
        its own end open, so the bytes wait there for the next host) takes nothing; any other
        error loses the bytes."""
        try:
            return os.write(self._master, data)
        except BlockingIOError:
            return 0
        except OSError:
            return len(data)

    def close(self) -> None:
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._master = self._slave = -1


class TcpLine(Line):
    """A TCP listener serving one host at a time; the host opens :attr:`port`
    (``socket://HOST:PORT``, with the port actually bound when 0 was asked for). A host
    that hangs up is a line without a host: the next one may connect."""

    def __init__(self, host: str, port: int, baud: int | str = BAUD) -> None:
        super().__init__(baud)
        v6 = ":" in host
        self._listener = socket.create_server(
            (host, port), family=socket.AF_INET6 if v6 else socket.AF_INET, backlog=1)
        self._listener.setblocking(False)
        self._client: socket.socket | None = None
        bound_host, bound_port = self._listener.getsockname()[:2]
        self.port = f"socket://{f'[{bound_host}]' if v6 else bound_host}:{bound_port}"
        """What the host passes to pyserial (``serial://`` + this)."""

    @classmethod
    def from_url(cls, url: str, baud: int | str = BAUD) -> TcpLine:
        """The listener of ``tcp://HOST:PORT``; a ConfigError (one line) for anything else or
        an address that cannot be bound."""
        parts = urlsplit(url)
        try:
            port = parts.port
        except ValueError:
            port = None
        if parts.scheme != "tcp" or not parts.hostname or port is None \
                or parts.path not in ("", "/") or parts.query:
            raise ConfigError(f"--listen {url!r}: expected {LISTEN_FORM}")
        try:
            return cls(parts.hostname, port, baud)
        except OSError as exc:
            raise ConfigError(f"--listen {url!r}: cannot listen there ({exc.strerror or exc}); "
                              f"expected {LISTEN_FORM} on an address of this machine") from None

    def recv(self, timeout: float) -> bytes:
        """Bytes from the host within ``timeout`` s; accepts a host when none is connected."""
        client = self._client
        sock = self._listener if client is None else client
        try:
            ready, _, _ = select.select((sock,), (), (), timeout)
        except (OSError, ValueError):
            return b""
        if not ready:
            return b""
        if client is None:
            with contextlib.suppress(OSError):
                conn, _ = self._listener.accept()
                conn.setblocking(False)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._client = conn
            return b""
        try:
            data = client.recv(4096)
        except BlockingIOError:
            return b""
        except OSError:
            data = b""
        if not data:  # the host hung up
            self._drop_client()
        return data

    def _write(self, data: bytearray) -> int:
        """A full socket buffer takes what it can; without a host (none connected, or the
        connection broken) the bytes are lost, as on a line without a host."""
        if self._client is None:
            return len(data)
        try:
            return self._client.send(data)
        except BlockingIOError:
            return 0
        except OSError:
            return len(data)

    def _drop_client(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            with contextlib.suppress(OSError):
                client.close()

    def close(self) -> None:
        self._drop_client()
        with contextlib.suppress(OSError):
            self._listener.close()
