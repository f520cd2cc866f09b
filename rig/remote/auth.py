"""Who may use a run's control socket (docs/live.md, "Authentication").

A TCP socket takes a per-run token (``secrets.token_urlsafe``, as Jupyter's server token): the
run prints it and writes it, mode 0600, to :func:`token_path` beside its log, as one JSON object
``{"control": ADDRESS, "token": TOKEN, "pid": PID}``; a client sends it first (``{"op": "auth",
"token": ...}``). A Unix socket is 0600 and, where the kernel tells (``SO_PEERCRED``), takes
only a peer of the run's own user or root.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import socket
import struct
from pathlib import Path

from ecp210.errors import ConfigError

TOKEN_ENV = "ECP210_TOKEN"
"""The environment variable a client reads the token from (after ``token=`` and the file)."""

SUFFIX = ".token"


def new_token() -> str:
    """A fresh token: 32 random bytes, URL-safe text."""
    return secrets.token_urlsafe(32)


def token_path(log: str | os.PathLike[str]) -> Path:
    """The token file of the run logging to ``log`` (``run.mcap`` -> ``run.mcap.token``)."""
    return Path(f"{os.fspath(log)}{SUFFIX}")


def write_token(path: Path, address: str, token: str) -> None:
    """Create ``path`` mode 0600 (never through a link); a file left by a run that ended is
    replaced, one of a live run is refused (ConfigError)."""
    data = json.dumps({"control": address, "token": token, "pid": os.getpid()}) + "\n"
    for _ in range(2):
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
        except FileExistsError:
            _clear_stale(path)
            continue
        except OSError as exc:
            raise ConfigError(f"control token file {path}: cannot write: "
                              f"{exc.strerror or exc}") from None
        with os.fdopen(fd, "w") as f:
            os.fchmod(f.fileno(), 0o600)
            f.write(data)
        return
    raise ConfigError(f"control token file {path}: exists (another run writes it)")


def _clear_stale(path: Path) -> None:
    pid = _pid_of(path)
    if pid is not None and pid != os.getpid() and _alive(pid):
        raise ConfigError(f"control token file {path}: the run of pid {pid} uses it")
    with contextlib.suppress(FileNotFoundError):
        path.unlink()


def _pid_of(path: Path) -> int | None:
    try:
        pid = json.loads(path.read_text(encoding="utf-8")).get("pid")
    except (OSError, ValueError, AttributeError):
        return None
    return pid if isinstance(pid, int) and pid > 0 else None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True  # someone else's process
    return True


def read_token(path: str | os.PathLike[str]) -> tuple[str, str]:
    """``(address, token)`` of a token file; ConfigError with one line if it cannot be read."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        address, token = data["control"], data["token"]
    except OSError as exc:
        raise ConfigError(f"control token file {path}: cannot read: "
                          f"{exc.strerror or exc}") from None
    except (ValueError, TypeError, KeyError):
        raise ConfigError(f"control token file {path}: not a token file (JSON with "
                          "'control' and 'token')") from None
    if not isinstance(address, str) or not isinstance(token, str):
        raise ConfigError(f"control token file {path}: not a token file (JSON with "
                          "'control' and 'token')")
    return address, token


def peer_allowed(sock: socket.socket) -> bool:
    """A Unix socket's peer is the run's own user or root (True where the kernel does not say:
    the socket file's mode 0600 is then the only gate)."""
    option = getattr(socket, "SO_PEERCRED", None)
    if option is None:
        return True
    try:
        _pid, uid, _gid = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, option,
                                                               struct.calcsize("3i")))
    except OSError:
        return False
    return uid in (0, os.geteuid())
