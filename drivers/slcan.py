"""python-can's slcan interface with a buffered line reader, for a 1 kHz loop.

python-can 4.6's ``slcanBus`` reads one byte per system call (about 0.7 ms for the SAMPLE +
STATUS pair over a pty) and drains the output after every write (``tcdrain``: up to tens of ms on
a pty whose reader is busy). This subclass reads whatever is waiting, returns complete lines,
writes without draining, and decodes lines as ASCII with replacement, so a garbled byte on the
adapter's serial link costs one frame (python-can then raises ValueError on it) instead of
wedging the line buffer.
"""

from __future__ import annotations

import time

from can.exceptions import error_check
from can.interfaces.slcan import slcanBus

TERMINATORS = b"\r\a"


class BufferedSlcanBus(slcanBus):
    """``slcanBus`` with chunked reads and undrained writes; same constructor."""

    def _read(self, timeout: float | None) -> str | None:
        buf = self._buffer
        port = self.serialPortOrig
        deadline = None if timeout is None else time.monotonic() + timeout
        with error_check("Could not read from serial device"):
            while True:
                for i, byte in enumerate(buf):
                    if byte in TERMINATORS:
                        line = bytes(buf[:i + 1])
                        del buf[:i + 1]
                        return line.decode("ascii", "replace")
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                # blocks for at most the port's timeout (python-can's default: 1 ms)
                buf.extend(port.read(max(1, port.in_waiting)))

    def _write(self, string: str) -> None:
        with error_check("Could not write to serial device"):
            self.serialPortOrig.write(string.encode() + self.LINE_TERMINATOR)
