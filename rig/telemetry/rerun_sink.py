"""Rerun sink of a run: a :class:`~.rerun_writer.RerunWriter` in its own process.

:class:`RerunSink`, the telemetry sink of a run, runs a :class:`RerunWriter` in a child Python
process (``serve``) and feeds it through a pipe with the raw float64 rows, one write per
``batch`` rows or ``max_delay`` s. Measured here (docs/benchmarks.md, rerun): in the loop's
process the Rerun calls cost the telemetry thread 17-40 µs of interpreter time per tick row
(the Arrow columns and 9 ``send_columns`` of a 100-row batch: 2-4 ms holding the GIL, in which
the tick waited), and brought 5 Rust threads and ~1.4 GB more locked memory (``mlockall``).
Through the pipe the telemetry thread spends ~0.6 µs per row and never blocks: the write end is
non-blocking, what the pipe cannot take waits in a bounded backlog, and rows beyond it are
dropped from the live view (counted, reported; the MCAP log keeps every tick). The writer
ignores SIGINT (Ctrl-C is the loop's) and, if the loop's process dies, still finishes the
recording from what reached the pipe. The loop's process never imports Rerun.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import select
import signal
import struct
import subprocess
import sys
import time
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np

from ecp210.rig.telemetry.rerun_writer import (
    NO_DISPLAY,
    RerunWriter,
    check_options,
    disable,
    headless,
    log,
)

_HEAD = struct.Struct("<cI")
"""Pipe frame header: kind (C config, T ticks, E event, Q quit) and payload length."""
_PIPE_SIZE = 1 << 20
_F_SETPIPE_SZ = 1031
_CHILD = "from ecp210.rig.telemetry.rerun_sink import serve; serve()"


class RerunSink:
    """Telemetry sink streaming to Rerun through a :class:`RerunWriter` in a child process
    (see the module docstring); ``backlog`` bytes may wait for the pipe before rows are
    dropped from the live view."""

    def __init__(self, mode: str, addr: str = "", *, batch: int = 100, max_delay: float = 0.1,
                 name: str = "ecp210", backlog: int = 16 << 20, avoid_cpu: int = -1,
                 limits: dict[str, float] | None = None,
                 edges: Sequence[float] = ()) -> None:
        check_options(mode, addr, batch, max_delay)
        self.essential = mode == "save"
        """A saved ``.rrd`` is a record (its failure stops the run); a live view is not."""
        self.mode, self.addr, self.name, self.backlog = mode, addr, name, backlog
        self.batch, self.max_delay = batch, max_delay
        self.avoid_cpu = avoid_cpu
        """The loop's CPU (``[loop] cpu``; -1 = none): the writer process and the threads of
        Rerun's SDK run on the other CPUs (measured: Rerun's gRPC work beside the tick on its
        CPU costs overruns with ``--rerun-connect``)."""
        self._opts = {"mode": mode, "addr": addr, "batch": batch, "max_delay": max_delay,
                      "name": name, "limits": dict(limits or {}),
                      "edges": [float(t) for t in edges]}
        self.enabled = True
        self.sent = 0
        """Tick rows the writer process sent to Rerun (known once closed)."""
        self.dropped = 0
        """Tick rows left out of the live view because the writer process fell behind."""
        self.pid = 0
        """Process id of the writer (0 before ``open`` or when disabled)."""
        self._proc: subprocess.Popen[bytes] | None = None
        self._rows: list[np.ndarray] = []
        self._nrows = 0
        self._handed = time.monotonic()
        self._out: deque[memoryview] = deque()
        self._nout = 0

    def open(self, fields: tuple[str, ...]) -> None:
        """Start the writer process and wait until its recording is open (or refused)."""
        if self.mode == "spawn" and headless():
            disable(self, NO_DISPLAY)
            return
        proc = subprocess.Popen([sys.executable, "-c", _CHILD], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE)
        cpus = os.sched_getaffinity(0) - {self.avoid_cpu}
        if self.avoid_cpu >= 0 and cpus:
            # before the configuration goes out: the SDK's threads, started then, inherit it
            with contextlib.suppress(OSError):
                os.sched_setaffinity(proc.pid, cpus)
        assert proc.stdin is not None
        cfg = json.dumps({**self._opts, "fields": list(fields)}).encode()
        try:
            proc.stdin.write(_HEAD.pack(b"C", len(cfg)) + cfg)
            proc.stdin.flush()
        except BrokenPipeError:
            pass
        status = _read_status(proc, 120.0)
        if not status.get("enabled"):
            self.enabled = False
            _end(proc)
            # the recording asked for cannot be made: a sink failure (the run's exit says so)
            raise RuntimeError(status.get("why", "the Rerun writer could not start"))
        fd = proc.stdin.fileno()
        with contextlib.suppress(OSError):
            fcntl.fcntl(fd, _F_SETPIPE_SZ, _PIPE_SIZE)
        os.set_blocking(fd, False)
        self._proc, self._fd, self.pid = proc, fd, proc.pid
        self._ncols = len(fields)

    def write_ticks(self, rows: np.ndarray) -> None:
        """Collect the rows; hand them to the writer process once ``batch`` are pending (one
        pipe write per batch, not per drain cycle). Never blocks."""
        if self._proc is None or not len(rows):
            return
        self._rows.append(rows)
        self._nrows += len(rows)
        if self._nrows >= self.batch:
            self._hand()

    def write_event(self, t: float, kind: str, text: str, wall_ns: int) -> None:
        """Queue an event for the writer process (kept even when ticks are dropped)."""
        if self._proc is None:
            return
        self._hand()
        self._queue(b"E", json.dumps([t, kind, text, wall_ns]).encode())

    def flush(self) -> None:
        """Hand over rows that have waited ``max_delay``, and to the pipe what it can take
        of the backlog (the writer keeps its own pace)."""
        if self._proc is None:
            return
        if time.monotonic() - self._handed >= self.max_delay:
            self._hand()
        self._pump()

    def close(self) -> None:
        """Hand over everything, let the writer finish the recording, wait for it; safe
        twice."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        os.set_blocking(self._fd, True)
        with contextlib.suppress(RuntimeError):  # raised again below
            self._hand()
            self._queue(b"Q", b"")
        status = _read_status(proc, 120.0)
        code = _end(proc)
        self.sent = int(status.get("sent", 0))
        if self.dropped:
            log.warning("ecp210: %d tick rows left out of the Rerun live view (writer process "
                        "behind by more than %d bytes)", self.dropped, self.backlog)
        if "sent" not in status:
            raise RuntimeError(f"the Rerun writer process ended (exit code {code}) before "
                               "finishing the recording")

    def _hand(self) -> None:
        """The pending rows as one frame for the writer, or dropped when the backlog is full."""
        self._handed = time.monotonic()
        if not self._rows:
            return
        rows = np.concatenate(self._rows) if len(self._rows) > 1 else self._rows[0]
        self._rows, self._nrows = [], 0
        if self._nout > self.backlog:
            if not self.dropped:
                log.warning("ecp210: the Rerun writer process falls behind; tick rows are left "
                            "out of the live view (the MCAP log keeps them)")
            self.dropped += len(rows)
            return
        self._queue(b"T", np.asarray(rows, dtype=np.float64).tobytes())

    def _queue(self, kind: bytes, data: bytes) -> None:
        """Append a frame to the backlog and write what the pipe takes."""
        for part in (_HEAD.pack(kind, len(data)), data):
            self._out.append(memoryview(part))
            self._nout += len(part)
        self._pump()

    def _pump(self) -> None:
        """Write what the pipe takes now (all of it when blocking); no copy of the backlog."""
        out = self._out
        try:
            while out:
                n = os.write(self._fd, out[0])
                self._nout -= n
                if n < len(out[0]):
                    out[0] = out[0][n:]
                else:
                    out.popleft()
        except BlockingIOError:
            return
        except BrokenPipeError:
            out.clear()
            self._nout = 0
            proc, self._proc = self._proc, None
            code = _end(proc) if proc is not None else None
            raise RuntimeError(f"the Rerun writer process ended (exit code {code})") from None


def _read_status(proc: subprocess.Popen[bytes], timeout: float) -> dict[str, Any]:
    """The next status line of the writer process; its log lines are logged here."""
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    line = proc.stdout.readline() if ready else b""
    if not line:
        return {"why": f"the Rerun writer process gave no answer in {timeout:g} s"
                       if not ready else "the Rerun writer process ended early"}
    status = json.loads(line)
    for text in status.pop("log", []):
        log.warning("%s", text)
    return status


def _end(proc: subprocess.Popen[bytes]) -> int | None:
    """Close the pipes and reap the writer process (killed if it hangs)."""
    for f in (proc.stdin, proc.stdout):
        with contextlib.suppress(OSError):
            if f is not None:
                f.close()
    try:
        return proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


class _Collect(logging.Handler):
    """Keeps the writer's log lines for the parent (which logs them; the child stays silent)."""

    def __init__(self) -> None:
        super().__init__()
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(record.getMessage())

    def take(self) -> list[str]:
        lines, self.lines = self.lines, []
        return lines


def serve() -> None:
    """The writer process: frames from stdin into a :class:`RerunWriter`, status lines on the
    original stdout (anything else the SDK prints goes to stderr)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the loop; EOF ends us
    os.environ.setdefault("RUST_LOG", "warn")  # a spawned viewer's INFO lines stay out of the run
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    status = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    collect = _Collect()
    log.addHandler(collect)
    log.propagate = False

    def report(**kw: Any) -> None:
        status.write(json.dumps({**kw, "log": collect.take()}) + "\n")
        status.flush()

    frames = _Frames(0)
    frame = frames.next(None)
    if frame is None or frame[0] != b"C":
        return
    opts = json.loads(frame[1])
    fields = tuple(opts.pop("fields"))
    writer = RerunWriter(**opts)
    writer.open(fields)
    report(enabled=writer.enabled, **({} if writer.enabled else {"why": writer.why}))
    if not writer.enabled:
        return
    ncols = len(fields)
    while (frame := frames.next(writer.max_delay, writer.flush)) is not None:
        kind, data = frame
        if kind == b"T":
            writer.write_ticks(np.frombuffer(data, dtype=np.float64).reshape(-1, ncols))
        elif kind == b"E":
            writer.write_event(*json.loads(data))
        elif kind == b"Q":
            break
        writer.flush()
    writer.close()
    report(sent=writer.sent)


class _Frames:
    """Frames from a pipe, read in large chunks."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.buf = bytearray()

    def next(self, idle: float | None, on_idle: Any = None) -> tuple[bytes, bytes] | None:
        """The next frame (kind, payload); ``on_idle()`` every ``idle`` s without input;
        None at the end of the input."""
        while True:
            if len(self.buf) >= _HEAD.size:
                kind, n = _HEAD.unpack_from(self.buf)
                end = _HEAD.size + n
                if len(self.buf) >= end:
                    data = bytes(self.buf[_HEAD.size:end])
                    del self.buf[:end]
                    return kind, data
            if idle is not None and not select.select([self.fd], [], [], idle)[0]:
                on_idle()
                continue
            chunk = os.read(self.fd, 1 << 20)
            if not chunk:
                return None
            self.buf += chunk
