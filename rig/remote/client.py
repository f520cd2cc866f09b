"""The Python client of a run's control socket: ``ecp210.connect(addr)`` (docs/live.md)::

    with ecp210.connect("/tmp/rig.sock") as rig:
        rig.set({"controller.beta": 0.5, "reference.x2d": 0.01})   # one group, one tick
        rig.set(reference__x2d=0.015)                              # '__' stands for '.'
        rig.get()                                                  # every live key's value
"""

from __future__ import annotations

import json
import socket
from collections.abc import Mapping
from typing import Any

from ecp210.errors import ChangeRejected, ControlError
from ecp210.rig.remote.wire import MAX_LINE, encode, parse_address


class Client:
    """One connection to ``ecp210 run --control ADDR``; requests are answered in order."""

    def __init__(self, address: str, *, timeout: float = 5.0) -> None:
        self.address = parse_address(address, allow_remote=True)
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


def connect(address: str, *, timeout: float = 5.0) -> Client:
    """A :class:`Client` of the run listening on ``address`` (a Unix socket path or
    ``tcp://127.0.0.1:PORT``)."""
    return Client(address, timeout=timeout)
