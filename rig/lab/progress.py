"""Live view of a run on stderr, from its own thread: a progress bar (lockstep) or a status line
(real time: tick rate, overruns, x2 error, u, fault state); and :class:`ProgressLine`, the bar
of the batch studies (sweep, tune).

The tick never prints: this thread wakes every ``interval`` s and reads only counters the loop
keeps anyway (``Executive.i``, the clock's overrun counters, the safety latch) and the last row
of the preallocated tick array. It is started before the real-time knobs, so it does not
inherit SCHED_FIFO.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from typing import TYPE_CHECKING, TextIO

if TYPE_CHECKING:
    from ecp210.rig.loop import Executive


def bar(fraction: float, width: int = 24) -> str:
    """``[#####-------]`` for a fraction in [0, 1]."""
    n = max(0, min(width, round(fraction * width)))
    return "[" + "#" * n + "-" * (width - n) + "]"


def eta(elapsed: float, done: float, total: float) -> str:
    """``eta   12.3 s``: the time left at the rate so far; ``eta     -- s`` until there is a
    rate (nothing done yet, or no time elapsed), never ``nan``."""
    if done >= total:
        return f"eta {0.0:6.1f} s"
    if done <= 0 or not 0.0 < elapsed < math.inf:
        return f"eta {'--':>6} s"
    return f"eta {elapsed * (total - done) / done:6.1f} s"


class ProgressLine:
    """A progress bar with elapsed time and ETA on ``stream``: redrawn with ``\\r`` on a
    terminal, otherwise one line per tenth of the work (and the last one)."""

    def __init__(self, total: float, stream: TextIO | None = None) -> None:
        self.total = max(total, 1e-300)
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty()
        self._shown = -1
        self._w0 = time.perf_counter()

    def update(self, done: float, text: str, *, final: bool = False) -> None:
        """Show ``done`` of ``total`` followed by ``text``."""
        tenth = int(10 * done // self.total)
        if not self.tty and tenth == self._shown and not final:
            return
        self._shown = tenth
        el = time.perf_counter() - self._w0
        f = done / self.total
        line = f"{bar(f)} {100 * f:3.0f}%  {text}  {el:6.1f} s  {eta(el, done, self.total)} "
        self.stream.write("\r" + line if self.tty else line + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End the redrawn line (on a terminal)."""
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def status_line(ex: Executive, rate: float, speed: float) -> str:
    """One line describing the run right now (``rate``: ticks/s, ``speed``: × real time)."""
    i = ex.i
    fields = ex.fields
    row = ex.last()
    x2d = (row[fields.index("x2d")] if "x2d" in fields else ex.config.controller.x2d
           ) if row is not None else 0.0
    x2e = (row[fields.index("x2")] - x2d) * 1e3 if row is not None else 0.0
    u = row[fields.index("u")] if row is not None else 0.0
    t, total = i * ex.period, ex.n_ticks * ex.period
    s = ex.safety
    state = f"FAULT {s.reason}" if s.faulted else "ok"
    clock = ex.clock
    if clock.realtime:
        return (f"t {t:7.2f}/{total:.2f} s  {rate:6.0f} Hz  overruns {clock.overruns} "
                f"(missed {clock.missed_total})  x2 err {x2e:+7.3f} mm  u {u:+6.3f} N  {state}")
    return (f"{bar(i / ex.n_ticks)} {100 * i / ex.n_ticks:3.0f}%  {t:6.2f}/{total:.2f} s  "
            f"{speed:5.1f}× real time  x2 err {x2e:+7.3f} mm  u {u:+6.3f} N  {state}")


class LiveStatus:
    """The :class:`~ecp210.rig.loop.Live` view: :func:`status_line` redrawn with ``\\r`` on a
    terminal, plus one-line notes (the real-time knobs at start)."""

    def __init__(self, stream: TextIO | None = None, interval: float = 0.2,
                 tty: bool | None = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.interval = interval
        self.tty = self.stream.isatty() if tty is None else tty
        """Redraw the status line (only on a terminal by default); notes are always written."""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._ex: Executive | None = None
        self._width = 0
        self._last = (0.0, 0.0)

    def start(self, executive: Executive) -> None:
        self._ex = executive
        if self.tty:
            self._thread = threading.Thread(target=self._run, name="ecp210-status",
                                            daemon=True)
            self._thread.start()

    def note(self, text: str) -> None:
        """A line of its own (the status line, if any, is redrawn after it)."""
        with self._lock:
            self.stream.write("\r" + text.ljust(self._width) + "\n" if self.tty else text + "\n")
            self.stream.flush()

    def stop(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
            self._show(*self._last)
            self.stream.write("\n")
            self.stream.flush()

    def _show(self, rate: float, speed: float) -> None:
        assert self._ex is not None
        line = status_line(self._ex, rate, speed)
        with self._lock:
            pad = max(0, self._width - len(line))
            self._width = len(line)
            self.stream.write("\r" + line + " " * pad)
            self.stream.flush()

    def _run(self) -> None:
        ex = self._ex
        assert ex is not None
        i0, w0 = ex.i, time.perf_counter()
        while not self._stop.wait(self.interval):
            i, w = ex.i, time.perf_counter()
            rate = (i - i0) / (w - w0) if w > w0 else 0.0
            self._last = (rate, rate * ex.period)
            self._show(*self._last)
            i0, w0 = i, w
