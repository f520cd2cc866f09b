"""The control socket of a running loop (``ecp210 run --control ADDR``, docs/live.md).

One thread of its own (never the tick's) serves every connection with ``selectors``: it reads
lines, answers ``get`` from the configuration the loop runs with, and turns a ``set`` into a
validated :class:`~ecp210.rig.remote.change.Change` (:func:`prepare_change`) that it appends to
the loop's :class:`~ecp210.rig.remote.change.ChangeQueue`; it answers once the loop has
applied it (the tick and time), or says it is still queued after ``ack_timeout``. The tick
never waits on this thread: it only tests the queue.

Who may talk to it (:mod:`~ecp210.rig.remote.auth`): on TCP, a connection does nothing but
``auth`` until it has sent the run's token; a wrong token or any other request first is
answered and the connection closed. A Unix socket's peer must be the run's user or root.
Requests are the native ``{"op": ...}`` objects or JSON-RPC 2.0 (:mod:`.jsonrpc`).

Hostile input costs the loop nothing but this thread's time: a line that is not JSON (an HTTP
request line, a header) is answered with the reason and the connection closed; JSON of the
wrong shape is answered; a line past :data:`~ecp210.rig.remote.wire.MAX_LINE` bytes, a client
that does not read its replies, one idle for ``idle`` seconds, or one that has not
authenticated within ``auth_timeout`` seconds is disconnected. With ``max_clients``
connections open, a new one takes the slot of the oldest that has not authenticated; when
every slot is authenticated a new connection is closed at once. Rejected changes are
``set-rejected`` events, refused credentials ``auth-refused`` events (the first
:data:`AUTH_EVENTS`); the counts are one ``control`` event before the loop's ``stop``.
"""

from __future__ import annotations

import contextlib
import hmac
import os
import selectors
import socket
import stat
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ecp210.errors import ChangeRejected, ConfigError
from ecp210.rig.remote import jsonrpc
from ecp210.rig.remote.auth import new_token, peer_allowed, write_token
from ecp210.rig.remote.change import (
    ChangeQueue,
    config_keys,
    live_keys,
    prepare_change,
    value_of,
)
from ecp210.rig.remote.wire import MAX_LINE, Address, Refusal, decode, encode, parse_address


@dataclass
class _Client:
    sock: socket.socket
    authed: bool
    buf: bytearray = field(default_factory=bytearray)
    born: float = field(default_factory=time.monotonic)
    seen: float = field(default_factory=time.monotonic)
    """When it last made a request (bytes without one do not count)."""


AUTH_EVENTS = 10
"""``auth-refused`` events logged at most (the rest are counted)."""

NOT_AUTHENTICATED = ('not authenticated: send {"op": "auth", "token": TOKEN} first (the run\'s '
                     "token, in the file beside its log; docs/live.md); disconnected")


REQUEST_GAP = 2e-4
"""Pause (s) after each request answered: this thread shares the GIL with the tick, and a burst
of requests parsed back to back would hold it for up to the switch interval (5 ms); at most
5,000 requests/s is plenty for a control socket."""


class ControlServer:
    """Listens on ``address`` from construction (so a bad or busy address is refused before the
    driver opens); :meth:`serve` starts the thread for a built session, :meth:`close` ends it."""

    def __init__(self, address: str, *, allow_remote: bool = False, ack_timeout: float = 2.0,
                 max_clients: int = 16, idle: float = 30.0, auth_timeout: float = 5.0,
                 token: str | None = None, token_file: Path | None = None) -> None:
        self.address: Address = parse_address(address, allow_remote=allow_remote)
        if allow_remote and self.address.family != "tcp":
            raise ConfigError(f"control address {self.address}: --control-remote is for a "
                              "tcp://HOST:PORT address (a Unix socket is local)")
        self.ack_timeout, self.max_clients, self.idle = ack_timeout, max_clients, idle
        self.auth_timeout = auth_timeout
        self.requests = self.malformed = self.rejected = self.accepted = self.refused = 0
        self.unauthorized = 0
        self.token = (token or new_token()) if self.address.family == "tcp" else None
        """The run's token (TCP only): a client sends it before anything else."""
        self.token_file = token_file if self.token is not None else None
        self.queue: ChangeQueue | None = None
        self._controller: Any = None
        self._telemetry: Any = None
        self._view: Any = None
        """The configuration after every change accepted so far (applied or queued)."""
        self._next_id = 1
        self._acks: dict[int, tuple[int, float]] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sock = self._listen()
        if self.token_file is not None:
            try:
                write_token(self.token_file, str(self.address), self.token or "")
            except ConfigError:
                self._sock.close()
                raise

    def _listen(self) -> socket.socket:
        a = self.address
        if a.family == "unix":
            _clear_stale(a.path)
        sock = socket.socket(a.socket_family, socket.SOCK_STREAM)
        try:
            if a.family == "tcp":
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind(a.sockaddr)
            if a.family == "unix":
                os.chmod(a.path, 0o600)
            sock.listen(64)
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            raise ConfigError(f"control address {a}: cannot listen: {exc.strerror or exc}"
                              ) from None
        return sock

    # -- life ------------------------------------------------------------------------------

    def serve(self, session: Any) -> ChangeQueue:
        """Start serving changes to ``session`` (built, not run yet); returns the queue to hand
        to ``session.run(changes=...)``."""
        self.queue = ChangeQueue(session.config)
        self.queue.report = self.counts
        self._view = session.config
        self._controller = session.controller
        self._telemetry = session.telemetry
        if self._telemetry is not None:
            gate = "token required" if self.token is not None else "the run's user or root"
            self._telemetry.event(0.0, "control", f"listening on {self.address} ({gate}); live "
                                  f"keys: {', '.join(live_keys(session.config, self._controller))}")
        self._thread = threading.Thread(target=self._run, name="ecp210-control", daemon=True)
        self._thread.start()
        return self.queue

    def close(self) -> None:
        """Stop the thread, close every connection and the socket (the Unix path removed)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None
        with contextlib.suppress(OSError):
            self._sock.close()
        if self.token_file is not None:
            with contextlib.suppress(OSError):
                self.token_file.unlink()
        if self.address.family == "unix":
            with contextlib.suppress(OSError):
                os.unlink(self.address.path)

    def __enter__(self) -> ControlServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def counts(self) -> str:
        """What the socket has seen (the ``control`` event before the loop's ``stop``)."""
        return (f"{self.address}: {self.requests} requests, {self.accepted} changes "
                f"accepted, {self.rejected} rejected, {self.malformed} malformed, "
                f"{self.refused} connections refused, {self.unauthorized} unauthenticated")

    def announce(self) -> str | None:
        """The line the run prints at its start for a TCP socket: where, the token, its file."""
        if self.token is None:
            return None
        where = (f"in {self.token_file}, mode 0600: ecp210 set/get --log "
                 f"{str(self.token_file).removesuffix('.token')}" if self.token_file
                 else "no log, so no token file: ecp210 set/get --token or $ECP210_TOKEN")
        return f"control {self.address}: token {self.token} ({where})"

    def summary(self) -> str:
        return f"control {self.counts()}"

    # -- the thread ------------------------------------------------------------------------

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._sock, selectors.EVENT_READ, None)
        clients: dict[int, _Client] = {}
        try:
            while not self._stop.is_set():
                for key, _ in sel.select(timeout=0.1):
                    if key.data is None:
                        self._accept(sel, clients)
                    else:
                        self._read(sel, clients, key.data)
                self._expire(sel, clients)
        finally:
            for c in list(clients.values()):
                self._drop(sel, clients, c)
            sel.close()

    def _accept(self, sel: selectors.BaseSelector, clients: dict[int, _Client]) -> None:
        """Take every connection waiting (a burst of connects empties the backlog)."""
        while True:
            try:
                sock, _ = self._sock.accept()
            except (BlockingIOError, InterruptedError, ConnectionAbortedError):
                return
            except OSError:  # out of file descriptors: the next select tries again
                return
            authed = self.token is None
            if authed and not peer_allowed(sock):
                self._refused_auth("a Unix peer of another user")
                sock.close()
                continue
            if len(clients) >= self.max_clients and not self._free_slot(sel, clients):
                self.refused += 1
                sock.close()
                continue
            sock.setblocking(False)
            c = _Client(sock, authed)
            clients[sock.fileno()] = c
            sel.register(sock, selectors.EVENT_READ, c)

    def _free_slot(self, sel: selectors.BaseSelector, clients: dict[int, _Client]) -> bool:
        """Close the oldest connection that has not authenticated; False when there is none
        (an authenticated session is never closed for a newcomer)."""
        waiting = [c for c in clients.values() if not c.authed]
        if waiting:
            self._drop(sel, clients, min(waiting, key=lambda c: c.born))
        return bool(waiting)

    def _drop(self, sel: selectors.BaseSelector, clients: dict[int, _Client], c: _Client) -> None:
        with contextlib.suppress(KeyError, ValueError):
            sel.unregister(c.sock)
        clients.pop(c.sock.fileno(), None)
        c.sock.close()

    def _expire(self, sel: selectors.BaseSelector, clients: dict[int, _Client]) -> None:
        now = time.monotonic()
        for c in [c for c in clients.values() if (c.seen < now - self.idle if c.authed
                                                  else c.born < now - self.auth_timeout)]:
            self._drop(sel, clients, c)

    def _read(self, sel: selectors.BaseSelector, clients: dict[int, _Client],
              c: _Client) -> None:
        try:
            data = c.sock.recv(MAX_LINE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._drop(sel, clients, c)
            return
        c.buf += data
        while (end := c.buf.find(b"\n")) >= 0:
            line = bytes(c.buf[:end])
            del c.buf[:end + 1]
            reply, close = self._answer(c, line.rstrip(b"\r"))
            if (reply is not None and not self._send(c, reply)) or close:
                self._drop(sel, clients, c)
                return
            c.seen = time.monotonic()
            time.sleep(REQUEST_GAP)  # the GIL back to the tick thread between requests
        if len(c.buf) >= MAX_LINE:
            self.requests += 1
            self.malformed += 1
            self._send(c, {"ok": False, "error": f"request line longer than {MAX_LINE} bytes; "
                           "disconnected"})
            self._drop(sel, clients, c)

    def _send(self, c: _Client, reply: dict[str, Any] | list[Any]) -> bool:
        """Write one reply; False when the client does not take it whole (then dropped)."""
        data = encode(reply)
        try:
            return c.sock.send(data) == len(data)
        except OSError:
            return False

    # -- requests --------------------------------------------------------------------------

    def _answer(self, c: _Client, line: bytes) -> tuple[Any, bool]:
        """The reply to one line (None: none) and whether to close the connection after it; a
        failure of ours is answered too, never fatal to the thread (the run goes on without
        changes rather than without its socket)."""
        try:
            return self._reply(c, line)
        except Exception as exc:  # a bug here must not end the server thread
            return {"ok": False, "error": f"internal error: {type(exc).__name__}: {exc}"}, False

    def _reply(self, c: _Client, line: bytes) -> tuple[Any, bool]:
        try:
            msg = decode(line)
        except ChangeRejected as exc:  # not the protocol (an HTTP request line, a header)
            self.requests += 1
            self.malformed += 1
            return {"ok": False, "error": str(exc)}, True
        if jsonrpc.is_jsonrpc(msg):
            return jsonrpc.serve(msg, lambda op, args: self._call(c, op, args))
        try:
            if not isinstance(msg, dict):
                self.requests += 1
                self.malformed += 1
                raise Refusal("params", 'request must be a JSON object {"op": "set" | "get" | '
                              '"auth", ...}')
            return {"ok": True, **self._call(c, msg.get("op"), msg)}, False
        except Refusal as r:
            return {"ok": False, "error": str(r)}, r.close

    def _call(self, c: _Client, op: object, args: dict[str, Any]) -> dict[str, Any]:
        """One request's result; :class:`Refusal` when it is answered with an error."""
        self.requests += 1
        if op == "auth":
            return self._auth(c, args.get("token"))
        if not c.authed:
            self._refused_auth("a request before auth")
            raise Refusal("unauthorized", NOT_AUTHENTICATED, close=True)
        if op == "get":
            return self._get(args.get("keys"))
        if op == "set":
            return self._set(args.get("set"))
        self.malformed += 1
        raise Refusal("method", f"op {op!r}: must be 'set', 'get' or 'auth'")

    def _auth(self, c: _Client, token: object) -> dict[str, Any]:
        if not c.authed:
            good = self.token is not None and isinstance(token, str) and hmac.compare_digest(
                token.encode(), self.token.encode())
            if not good:
                self._refused_auth("a wrong token")
                raise Refusal("unauthorized", "token refused; disconnected", close=True)
            c.authed = True
        return {"auth": True}

    def _refused_auth(self, what: str) -> None:
        self.unauthorized += 1
        if self._telemetry is not None and self.unauthorized <= AUTH_EVENTS:
            self._telemetry.event(self.queue.t if self.queue else 0.0, "auth-refused",
                                  f"{self.address}: {what}; nothing changed")

    def _get(self, keys: object) -> dict[str, Any]:
        assert self.queue is not None
        cfg = self.queue.config
        live = list(live_keys(cfg, self._controller))
        if keys is None:
            keys = live
        if (not isinstance(keys, list) or not all(isinstance(k, str) for k in keys)
                or len(keys) > len(config_keys(cfg))):
            self.malformed += 1
            raise Refusal("params", "'keys' must be a list of 'section.key' strings")
        try:
            values = {k: value_of(cfg, k) for k in keys}
        except ChangeRejected as exc:
            raise Refusal("params", str(exc)) from None
        ex = self.queue.executive
        tick = round(ex.t / ex.period) if ex is not None and ex.i else -1  # -1: before tick 0
        return {"tick": tick, "t": self.queue.t, "values": values, "live": live}

    def _set(self, request: object) -> dict[str, Any]:
        queue = self.queue
        assert queue is not None
        try:
            if queue.closed:
                raise ChangeRejected("the run has ended; no change applied")
            change = prepare_change(self._view, self._controller, request, self._next_id)
        except ChangeRejected as exc:
            self.rejected += 1
            if self._telemetry is not None and isinstance(request, dict):
                self._telemetry.event(queue.t, "set-rejected", str(exc))
            raise Refusal("rejected", str(exc)) from None
        self._next_id += 1
        self._view = change.config
        queue.inbox.append(change)
        self.accepted += 1
        values = dict(change.values)
        until = time.monotonic() + self.ack_timeout
        while True:
            while queue.applied:
                cid, k, t = queue.applied.popleft()
                self._acks[cid] = (k, t)
            if change.id in self._acks:
                k, t = self._acks.pop(change.id)
                return {"applied": True, "tick": k, "t": t, "values": values}
            if queue.closed:
                raise Refusal("rejected", "the run ended before the change was applied")
            if time.monotonic() > until:
                return {"applied": False, "values": values,
                        "note": f"queued, not applied within {self.ack_timeout:g} s (the loop "
                                "has not reached a tick boundary yet)"}
            time.sleep(0.0005)


def _clear_stale(path: str) -> None:
    """Remove a Unix socket left by a run that died; refuse any other file or a live socket."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise ConfigError(f"control address unix:{path}: {exc.strerror}") from None
    if not stat.S_ISSOCK(st.st_mode):
        raise ConfigError(f"control address unix:{path}: exists and is not a socket")
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.settimeout(0.5)
        probe.connect(path)
    except OSError:
        try:
            os.unlink(path)  # nobody listens: a stale socket file
        except OSError as exc:
            raise ConfigError(f"control address unix:{path}: a stale socket file that cannot "
                              f"be removed ({exc.strerror}); remove it or pick another "
                              "path") from None
        return
    finally:
        probe.close()
    raise ConfigError(f"control address unix:{path}: another run is listening on it")
