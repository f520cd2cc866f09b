"""The host's side of a box-timed stream (protocol v2, ``docs/protocol.md`` section 7), shared
by the wires that carry it (``serial://...?stream=1``, ``can://...?stream=1``).

The box latches on its own timer and sends each sample unasked with its sample counter and its
clock; :class:`BoxStream` unwraps both, counts the samples that never came (gaps in the
counter) or that the loop skipped to catch up, flags a sample whose ``cmd_seq`` says the
command answering the previous one was late or lost, and keeps the sample the hardware clock
(``ecp210.rig.clock.HardwareClock``) waited for until the loop's :meth:`read`. A wire supplies
:meth:`BoxStream._next_frame`: the next sample's fields as they came, or None at a deadline.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from ecp210.drivers.base import RawSample, Status
from ecp210.drivers.protocol import STREAM_PERIOD_US, Unwrap
from ecp210.errors import DriverConfigError

if TYPE_CHECKING:
    from ecp210.drivers.base import DriverStats

TickFields = tuple[int, int, int, int, int, int, int]
"""One streamed sample as a wire decoded it: ``(seq, cmd_seq, t_us, enc1, enc2, status,
arrival_ns)``, ``seq`` and ``t_us`` still wrapped (16 bits; the wire's clock width), the arrival
on the host's monotonic clock."""


def stream_period_us(url: str, period: float) -> int:
    """The stream period (µs) for control period ``period`` (s); a DriverConfigError unless it
    is a whole number of µs the protocol allows."""
    lo, hi = STREAM_PERIOD_US
    us = period * 1e6
    if not (lo <= us <= hi and abs(us - round(us)) < 1e-6):
        raise DriverConfigError(
            f"driver URL {url!r}: stream=1 at a period of {period:g} s; allowed: a whole "
            f"number of µs from {lo} to {hi} ([loop] rate)")
    return round(us)


class BoxStream:
    """Mixin of a :class:`~ecp210.drivers.base.DriverBase` whose box streams; the driver calls
    :meth:`_stream_init` in its constructor and :meth:`_read_stream` from ``_read_internal``,
    and commands with :attr:`_tick_seq` while streaming."""

    stats: DriverStats
    note_error: Callable[[str], None]
    _cmd_seq: int
    _time: Unwrap

    def _stream_init(self) -> None:
        self._box_seq = Unwrap(16)
        self._last_box_seq = -1
        self._tick_seq = 0
        """The box's seq of the last sample read (a CMD in stream mode carries it)."""
        self._pending: RawSample | None = None
        """A sample :meth:`wait_sample` received, for the next :meth:`_read_stream`."""
        self._waited = False
        """:meth:`wait_sample` timed out: the next read is a miss at once."""

    def _next_frame(self, deadline: float) -> TickFields | None:
        """The wire's next streamed sample, None at ``deadline`` (monotonic s; 0: only what
        is already there); the wire handles (and counts) everything else it receives."""
        raise NotImplementedError

    def _read_stream(self, timeout: float) -> RawSample | None:
        raw, self._pending = self._pending, None
        if raw is None and not self._waited:
            got = self._next_tick(time.monotonic() + timeout)
            raw = None if got is None else got[0]
        self._waited = False
        if raw is None:
            self.note_error("timeout")
        return raw

    def wait_sample(self, timeout: float, newest: bool = True) -> tuple[RawSample, int] | None:
        """The hardware clock's wait (``stream=1``): block until a sample not returned yet is
        there, up to ``timeout`` s; ``newest``: skip to the newest queued one (else the
        oldest). Returns it in rig units with its arrival time (monotonic ns) and keeps it for
        the next ``read``; None at the timeout (the next read is then a miss at once)."""
        got = self._next_tick(time.monotonic() + timeout, newest)
        self._pending = None if got is None else got[0]
        self._waited = got is None
        return got

    def _next_tick(self, deadline: float, newest: bool = True) -> tuple[RawSample, int] | None:
        """The next sample (the newest queued one if ``newest``), or None at the deadline."""
        best = None
        while (fields := self._next_frame(deadline if best is None else 0.0)) is not None:
            raw = self._tick(fields)
            if raw is not None:
                if best is not None:
                    self.stats.lost += 1  # skipped: the loop is behind the box
                best = raw, fields[6]
                if not newest:
                    break
        return best

    def _tick(self, fields: TickFields) -> RawSample | None:
        """A streamed sample in rig units; None (a gap) when it is not ahead of the last one."""
        box_seq, cmd_seq, t_raw, enc1, enc2, status, _ = fields
        seq = self._box_seq(box_seq)
        t_us = self._time(t_raw)
        if seq is None or t_us is None or seq <= self._last_box_seq:
            self.note_error("gap")
            return None
        # the box counts from 0 at STREAM: before the first sample that came, all are lost
        self.stats.lost += seq - self._last_box_seq - 1
        self._last_box_seq = seq
        if cmd_seq != self._cmd_seq & 0xFFFF:
            self.note_error("gap")
            status |= Status.CMD_LOST
        self._tick_seq = box_seq
        return RawSample(seq, t_us * 1e-6, enc1, enc2, status)
