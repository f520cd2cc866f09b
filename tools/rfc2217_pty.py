"""pyserial's RFC 2217 server (``serial.rfc2217.PortManager``) in front of a pty -- the
emulator's (``ecp210 emulate serial`` prints it) -- so ``serial://rfc2217://`` can be tried and
measured without a serial server on the network (``tools/bench_drivers.py``)::

    python tools/rfc2217_pty.py /dev/pts/5     # prints rfc2217://127.0.0.1:PORT

A Linux pty has no modem lines: ``PortManager`` asks for them (TIOCMGET, "Inappropriate ioctl
for device") on a plain ``serial.Serial``; :class:`PtyPort` reports them as off and ignores
DTR/RTS changes. One client.
"""

from __future__ import annotations

import argparse
import contextlib
import socket
import sys
import threading
import time
from typing import Any

import serial
import serial.rfc2217


class PtyPort(serial.Serial):
    """A pty as the server's serial port: no modem lines to report or set (a pty has none)."""

    cts = dsr = ri = cd = False

    def _update_dtr_state(self) -> None:
        pass

    def _update_rts_state(self) -> None:
        pass


class Rfc2217Server:
    """pyserial's RFC 2217 port manager in front of the emulator's pty: a serial server as an
    ``rfc2217://`` client meets it (telnet escaping, option negotiation), one client."""

    def __init__(self, port: str) -> None:
        self.ser = PtyPort(port, timeout=0.01)
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.alive = True
        self.conn: socket.socket | None = None
        self.manager: Any = None
        self.threads = [threading.Thread(target=self._accept, daemon=True)]
        self.threads[0].start()

    def write(self, data: bytes) -> None:  # the manager's connection (telnet answers)
        if self.conn is not None:
            self.conn.sendall(data)

    def _accept(self) -> None:
        self.conn, _ = self.listener.accept()
        self.conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.conn.settimeout(0.05)
        self.manager = serial.rfc2217.PortManager(self.ser, self)
        reader = threading.Thread(target=self._to_host, daemon=True)
        reader.start()
        self.threads.append(reader)
        while self.alive:
            try:
                data = self.conn.recv(1024)
            except TimeoutError:
                continue
            except OSError:
                break
            if not data:
                break
            self.ser.write(b"".join(self.manager.filter(data)))

    def _to_host(self) -> None:
        while self.alive:
            data = self.ser.read(self.ser.in_waiting or 1)
            if data and self.conn is not None:
                with contextlib.suppress(OSError):
                    self.conn.sendall(b"".join(self.manager.escape(data)))

    def close(self) -> None:
        self.alive = False
        for th in self.threads:
            th.join(2)
        for thing in (self.conn, self.listener, self.ser):
            if thing is not None:
                with contextlib.suppress(OSError):
                    thing.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pty", help="the pty to serve (the emulator's)")
    ap.add_argument("--duration", type=float, default=3600.0, help="seconds to serve")
    args = ap.parse_args()
    server = Rfc2217Server(args.pty)
    print(f"rfc2217://127.0.0.1:{server.port}", flush=True)
    try:
        time.sleep(args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
