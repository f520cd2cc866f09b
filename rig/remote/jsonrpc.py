"""JSON-RPC 2.0 on the control socket (docs/live.md, "JSON-RPC 2.0").

The native requests' methods under their own names -- ``auth`` (``{"token": T}`` or ``[T]``),
``get`` (``{"keys": [...]}``, ``[key, ...]`` or none), ``set`` (``{"section.key": value}``) --
each answered ``{"jsonrpc": "2.0", "result": {...}, "id": ID}`` with the native reply's fields
but ``ok``, or ``"error": {"code": C, "message": M}``. Notifications (no ``id``) are carried
out and not answered; a batch (an array, at most :data:`MAX_BATCH`) is answered by an array.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ecp210.rig.remote.wire import Refusal

VERSION = "2.0"
MAX_BATCH = 16
"""Requests in one batch at most."""

INVALID_REQUEST = -32600
CODES = {"method": -32601, "params": -32602, "unauthorized": -32000, "rejected": -32001}
"""The error code of each kind of :class:`~ecp210.rig.remote.wire.Refusal`: the spec's
"method not found" and "invalid params", and two of the server range: not authenticated,
a change rejected."""

Call = Callable[[str, dict[str, Any]], dict[str, Any]]
"""The server's ``(op, arguments) -> result``, raising :class:`Refusal`."""

SHAPE = ('a JSON-RPC 2.0 request {"jsonrpc": "2.0", "method": "auth" | "get" | "set", '
         '"params": {...} | [...], "id": ...}')


def is_jsonrpc(msg: object) -> bool:
    """A JSON-RPC request (an object with ``jsonrpc``) or batch (an array)."""
    return isinstance(msg, list) or (isinstance(msg, dict) and "jsonrpc" in msg)


def serve(msg: object, call: Call) -> tuple[Any, bool]:
    """The reply to a request or batch (None: notifications only) and whether to close."""
    if not isinstance(msg, list):
        return _one(msg, call)
    if not msg or len(msg) > MAX_BATCH:
        return _error(None, INVALID_REQUEST, f"a batch holds 1 to {MAX_BATCH} requests"), False
    replies = []
    for m in msg:
        reply, close = _one(m, call)
        if reply is not None:
            replies.append(reply)
        if close:
            return replies or None, True
    return replies or None, False


def _one(m: object, call: Call) -> tuple[dict[str, Any] | None, bool]:
    if not isinstance(m, dict):
        return _error(None, INVALID_REQUEST, SHAPE), False
    rid = m.get("id")
    ok_id = rid is None or (isinstance(rid, str | int | float) and not isinstance(rid, bool))
    params = m.get("params", {})
    if (m.get("jsonrpc") != VERSION or not isinstance(m.get("method"), str) or not ok_id
            or not isinstance(params, dict | list)):
        return _error(rid if ok_id else None, INVALID_REQUEST, SHAPE), False
    try:
        reply = {"jsonrpc": VERSION, "result": call(m["method"], _arguments(m["method"], params)),
                 "id": rid}
        close = False
    except Refusal as r:
        reply, close = _error(rid, CODES[r.kind], str(r)), r.close
    return (reply if "id" in m else None), close


def _arguments(method: str, params: dict[str, Any] | list[Any]) -> dict[str, Any]:
    """The native request's fields of a method's ``params``."""
    if method == "set":
        return {"set": params}
    if isinstance(params, dict):
        return params
    if method == "get":
        return {"keys": params}
    if method == "auth" and len(params) == 1:
        return {"token": params[0]}
    return {"params": params}


def _error(rid: Any, code: int, message: str) -> dict[str, Any]:
    return {"jsonrpc": VERSION, "error": {"code": code, "message": message}, "id": rid}
