"""The control socket's address and framing: newline-delimited JSON (docs/live.md).

An address is a Unix socket path (``unix:PATH`` or any path) or ``tcp://HOST:PORT`` with a
loopback host (``127.0.0.0/8``, ``::1``, ``localhost``) unless the caller allows others. Every
request and every reply is one JSON value on one line of UTF-8, at most :data:`MAX_LINE` bytes:
an object (the native ``{"op": ...}`` or a JSON-RPC 2.0 request) or an array (a JSON-RPC
batch). A line that is not JSON at all (an HTTP request line, a header) is not the protocol.
"""

from __future__ import annotations

import ipaddress
import json
import socket
from typing import Any, NamedTuple

from ecp210.errors import ChangeRejected, ConfigError

MAX_LINE = 65536
"""Bytes of one request line at most (newline included); a longer line closes the connection."""


class Address(NamedTuple):
    """Where the control socket listens: ``family`` is ``"unix"`` (``path``) or ``"tcp"``."""

    family: str
    path: str = ""
    host: str = ""
    port: int = 0

    def __str__(self) -> str:
        if self.family == "unix":
            return f"unix:{self.path}"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"tcp://{host}:{self.port}"

    @property
    def sockaddr(self) -> Any:
        return self.path if self.family == "unix" else (self.host, self.port)

    @property
    def socket_family(self) -> int:
        if self.family == "unix":
            return socket.AF_UNIX
        return socket.AF_INET6 if ":" in self.host else socket.AF_INET


def parse_address(text: str, *, allow_remote: bool = False) -> Address:
    """The :class:`Address` of ``unix:PATH``, a path or ``tcp://HOST:PORT``; ConfigError with
    one line otherwise, and for a host that is not loopback unless ``allow_remote``."""
    where = f"control address {text!r}"
    if not isinstance(text, str) or not text:
        raise ConfigError(f"{where}: give a Unix socket path or tcp://127.0.0.1:PORT")
    if text.startswith("tcp://"):
        host, sep, port = text[len("tcp://"):].rpartition(":")
        host = host.removeprefix("[").removesuffix("]")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(f"{where}: must be tcp://HOST:PORT with a port in 1..65535")
        if not allow_remote and not _loopback(host):
            raise ConfigError(f"{where}: {host} is not a loopback address; the control socket "
                              "listens on 127.0.0.1, ::1 or localhost unless "
                              "--control-remote is given")
        return Address("tcp", host=host, port=int(port))
    if "://" in text:
        raise ConfigError(f"{where}: unknown scheme; use a Unix socket path or "
                          "tcp://127.0.0.1:PORT")
    path = text.removeprefix("unix:")
    if not path or len(path.encode()) > 100:
        raise ConfigError(f"{where}: a Unix socket path must be 1 to 100 bytes long")
    return Address("unix", path=path)


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Refusal(Exception):
    """A request answered with an error: ``kind`` is ``"params"`` (malformed), ``"method"``
    (unknown op), ``"unauthorized"`` or ``"rejected"`` (a change refused); ``close``: the
    connection is closed after the reply."""

    def __init__(self, kind: str, text: str, *, close: bool = False) -> None:
        super().__init__(text)
        self.kind, self.close = kind, close


def encode(message: dict[str, Any] | list[Any]) -> bytes:
    """One JSON line."""
    return json.dumps(message, allow_nan=False, separators=(",", ":")).encode() + b"\n"


def decode(line: bytes) -> Any:
    """The JSON value of one line (without its newline); ChangeRejected naming what is wrong:
    not UTF-8, not JSON (the server closes the connection on either)."""
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError:
        raise ChangeRejected("request is not UTF-8 text (one JSON object per line)") from None
    try:
        msg = json.loads(text, parse_constant=_no_constant)
    except (ValueError, RecursionError):
        raise ChangeRejected("request is not JSON (one JSON object per line)") from None
    return msg


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number")
