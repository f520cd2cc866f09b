"""The emulated box's end of the serial line: a pseudo-terminal or a TCP listener.

:class:`PtyLine` is the master side of a pty pair (the host opens :attr:`PtyLine.port`, a
``/dev/pts/N``); :class:`TcpLine` listens on ``tcp://HOST:PORT`` and serves one host at a
time (the host opens pyserial's ``socket://HOST:PORT``), so the emulated rig can sit on
another machine. Both move raw bytes only: framing, faults and the protocol are the
emulator's (:mod:`ecp210.drivers.box.emulator`).
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
import tty
from urllib.parse import urlsplit

from ecp210.errors import ConfigError

LISTEN_FORM = "tcp://HOST:PORT (e.g. tcp://127.0.0.1:5000; port 0: any free port)"


class PtyLine:
    """A pseudo-terminal pair; the host opens :attr:`port` (``/dev/pts/N``)."""

    def __init__(self) -> None:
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

    def send(self, data: bytes) -> None:
        """Bytes to the host; lost when it is not reading or not connected."""
        with contextlib.suppress(OSError):
            os.write(self._master, data)

    def close(self) -> None:
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._master = self._slave = -1


class TcpLine:
    """A TCP listener serving one host at a time; the host opens :attr:`port`
    (``socket://HOST:PORT``, with the port actually bound when 0 was asked for). A host
    that hangs up is a line without a host: the next one may connect."""

    def __init__(self, host: str, port: int) -> None:
        v6 = ":" in host
        self._listener = socket.create_server(
            (host, port), family=socket.AF_INET6 if v6 else socket.AF_INET, backlog=1)
        self._listener.setblocking(False)
        self._client: socket.socket | None = None
        bound_host, bound_port = self._listener.getsockname()[:2]
        self.port = f"socket://{f'[{bound_host}]' if v6 else bound_host}:{bound_port}"
        """What the host passes to pyserial (``serial://`` + this)."""

    @classmethod
    def from_url(cls, url: str) -> TcpLine:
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
            return cls(parts.hostname, port)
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

    def send(self, data: bytes) -> None:
        """Bytes to the host; lost when none is connected or its buffer is full."""
        if self._client is not None:
            with contextlib.suppress(OSError):
                self._client.send(data)

    def _drop_client(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            with contextlib.suppress(OSError):
                client.close()

    def close(self) -> None:
        self._drop_client()
        with contextlib.suppress(OSError):
            self._listener.close()
