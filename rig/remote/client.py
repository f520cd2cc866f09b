"""The Python client of a run's control socket: ``ecp210.connect(addr)`` (docs/live.md)::

    with ecp210.connect("/tmp/rig.sock") as rig:
        rig.set({"controller.beta": 0.5, "reference.x2d": 0.01})   # one group, one tick
        rig.set(reference__x2d=0.015)                              # '__' stands for '.'
        rig.get()                                                  # every live key's value

    with ecp210.connect("tcp://127.0.0.1:5020", log="run.mcap") as rig:  # the token beside it
        ...
"""

from __future__ import annotations

import json
import os
import socket
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ecp210.errors import ChangeRejected, ConfigError, ControlError
from ecp210.rig.remote.auth import TOKEN_ENV, read_token, token_path
from ecp210.rig.remote.wire import MAX_LINE, Address, encode, parse_address


class Client:
    """One connection to ``ecp210 run --control ADDR``; requests are answered in order. A TCP
    socket is authenticated first with the run's token (:func:`find_token`)."""

    def __init__(self, address: str, *, token: str | None = None,
                 log: str | os.PathLike[str] | None = None, timeout: float = 5.0) -> None:
        self.address = parse_address(address, allow_remote=True)
        secret = find_token(self.address, token, log) if self.address.family == "tcp" else None
        self._sock = socket.socket(self.address.socket_family, socket.SOCK_STREAM)
        self._sock.settimeout(timeout)
        try:
            self._sock.connect(self.address.sockaddr)
        except OSError as exc:
            self._sock.close()
            raise ControlError(f"control address {self.address}: cannot connect: "
                               f"{exc.strerror or exc} (is `ecp210 run --control` running?)"
                               ) from None
        self._buf = b""
        if secret is not None:
            reply = self.request({"op": "auth", "token": secret})
            if not reply.get("ok"):
                self.close()
                raise ConfigError(f"control address {self.address}: "
                                  f"{reply.get('error', 'token refused')}")

    def request(self, message: dict[str, Any]) -> dict[str, Any]:
        """Send one request object, return the reply object (``ok`` true or false)."""
        try:
            self._sock.sendall(encode(message))
            while b"\n" not in self._buf:
                chunk = self._sock.recv(MAX_LINE)
                if not chunk:
                    raise ControlError(f"control address {self.address}: the run closed the "
                                       "connection")
                self._buf += chunk
        except OSError as exc:
            raise ControlError(f"control address {self.address}: {exc}") from None
        line, _, self._buf = self._buf.partition(b"\n")
        return json.loads(line)

    def set(self, values: Mapping[str, Any] | None = None, /, **keys: Any) -> dict[str, Any]:
        """Change a group of keys at one tick: ``values`` by name (``"controller.beta"``) and
        ``keys`` with ``__`` for the dot (``controller__beta=0.5``). Returns the reply
        (``tick``, ``t`` when applied, ``values``); :class:`ChangeRejected` with the reason."""
        change = dict(values or {})
        change.update({k.replace("__", "."): v for k, v in keys.items()})
        reply = self.request({"op": "set", "set": change})
        if not reply.get("ok"):
            raise ChangeRejected(str(reply.get("error", "rejected")))
        return reply

    def get(self, *keys: str) -> dict[str, Any]:
        """The values of ``keys`` (``section.key``; default: every live key) in the run now."""
        reply = self.request({"op": "get", "keys": list(keys)} if keys else {"op": "get"})
        if not reply.get("ok"):
            raise ChangeRejected(str(reply.get("error", "rejected")))
        return dict(reply["values"])

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def find_token(address: Address, token: str | None = None,
               log: str | os.PathLike[str] | None = None) -> str:
    """The token of the run on a TCP ``address``: ``token``, else the file beside the run's
    ``log`` (``RUN.mcap.token``), else the environment's ``ECP210_TOKEN``; ConfigError naming
    the three when there is none, or when the file is another address's."""
    if token:
        return token
    if log is not None:
        path = token_path(log)
        where, secret = read_token(path)
        if parse_address(where, allow_remote=True).port != address.port:
            raise ConfigError(f"control token file {path}: is the token of {where}, not of "
                              f"{address}")
        return secret
    secret = os.environ.get(TOKEN_ENV, "")
    if secret:
        return secret
    raise ConfigError(f"control address {address}: a TCP control socket needs the run's token: "
                      "the file beside its log (--log RUN.mcap / log=, reads RUN.mcap.token), "
                      f"{TOKEN_ENV}, or --token / token=")


def connect(address: str, *, token: str | None = None, log: str | Path | None = None,
            timeout: float = 5.0) -> Client:
    """A :class:`Client` of the run listening on ``address`` (a Unix socket path or
    ``tcp://127.0.0.1:PORT``; for TCP the run's ``token``, or its ``log`` whose token file is
    read, or ``$ECP210_TOKEN``)."""
    return Client(address, token=token, log=log, timeout=timeout)
