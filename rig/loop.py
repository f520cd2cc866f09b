"""The loop executive: read -> update -> safety -> write -> push at absolute deadlines.

The executive owns time and safety; drivers own I/O; controllers own math (design.md, One
tick), in the manner of ros2_control's controller manager. It runs what
:func:`ecp210.rig.session.build` built and opened, and **owns** the driver and the telemetry
from then on: whatever happens, it writes 0 N and closes both.

One tick ``k`` (scheduled time ``t = k * period``)::

    clock.wait_next()          absolute deadline (real time) or virtual (lockstep)
    sample = driver.read()     read_us
    out = controller.step()    compute_us (controller + safety filter)
    u = safety.filter()        (given the controller's velocity estimates)
    driver.write(u)            write_us
    telemetry.push(record)     push_us (the hand-off alone), stored with tick k+1

The record is a :class:`~ecp210.rig.telemetry.handoff.TickBase` (built by name) followed by the
controller's signals, ``TICK_BASE_FIELDS + controller.fields``. The records of the last
``[loop] keep`` seconds are also kept in a float64 ring (``8 * len(fields)`` bytes per tick,
packed into with ``struct``: a third of the cost of a numpy row assignment) for the end-of-run
summary: memory is bounded whatever the run's length (the log has every tick).

0 N: written before the first tick (real drivers; a lockstep plant starts at rest with no
command, and a write would advance its virtual time), in the tick of any fault, and on every
way out -- normal end, exception, a stop signal (SIGINT, SIGTERM, SIGHUP -- the SSH session that
started the run closed -- and SIGQUIT, :mod:`ecp210.rig.signals`; exit 128 + N). Overruns are
recorded as ``overrun`` events, faults as ``fault`` events, the start (with the real-time knobs)
and the stop as ``start``/``stop`` events.

Live changes (``ecp210 run --control``, docs/live.md): a
:class:`~ecp210.rig.remote.change.ChangeQueue` hands finished changes over without a lock; each
tick tests it once, and a change waiting there is applied after the read and before the
controller's step, the whole group at once, and logged as a ``set`` event of that tick.
"""

from __future__ import annotations

import math
import mmap
import signal
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from ecp210.drivers.base import Driver
from ecp210.errors import DriverError, Ecp210Error
from ecp210.rig.clock import Clock, clock_name
from ecp210.rig.config import Config
from ecp210.rig.lab.metrics import RunMetrics, percentiles, run_metrics
from ecp210.rig.rt import RtState, apply_rt
from ecp210.rig.safety import SafetySupervisor
from ecp210.rig.signals import STOP_SIGNALS, take_over
from ecp210.rig.telemetry.handoff import TICK_BASE_FIELDS, TelemetryPort, TelemetryStats, TickBase
from ecp210.sample import Controller

if TYPE_CHECKING:
    from collections import deque
    from collections.abc import Callable

    from ecp210.rig.remote.change import Change, ChangeQueue

TIMING_FIELDS = ("late_us", "read_us", "compute_us", "write_us", "push_us")
"""Timing columns of the tick record (µs)."""

CLOCK_WORDS = {"lockstep": "lockstep", "realtime": "real time",
               "hardware": "hardware clock"}
"""How the start line names each clock (``[loop] clock``)."""

EXIT_OK, EXIT_FAULT = 0, 1



class Live(Protocol):
    """A live view of a running :class:`Executive` (``ecp210.rig.lab.progress``); its thread must
    only read the executive's counters and array, never touch the tick."""

    def start(self, executive: Executive) -> None: ...

    def note(self, text: str) -> None: ...

    def stop(self) -> None: ...


@dataclass
class RunResult:
    """What a run did: exit code, one-line message, every tick record and the counters."""

    exit_code: int
    status: str
    """``completed``, ``fault`` or the stop signal's name (``sigint``, ``sigterm``, ``sighup``,
    ``sigquit``)."""
    message: str
    fields: tuple[str, ...]
    data: np.ndarray
    """One row per tick kept (the last ``[loop] keep`` s of the run; all of a shorter run),
    one column per field (float64)."""
    period: float
    x2d: float
    realtime: bool
    clock: str = ""
    """The clock that ran (``lockstep``, ``realtime`` or ``hardware``, :data:`CLOCK_WORDS`);
    empty: named by ``realtime``."""
    fault_reason: str = ""
    fault_detail: str = ""
    overruns: int = 0
    missed: int = 0
    clamped: int = 0
    last_push_us: float = math.nan
    wall: float = 0.0
    """Wall-clock length of the tick loop (s)."""
    rt: list[str] = field(default_factory=list)
    telemetry: TelemetryStats | None = None
    n_ticks: int = -1
    """Ticks executed (``len(data)`` unless the run outgrew the kept window; -1: the same)."""
    driver_notes: list[str] = field(default_factory=list)
    """What the driver says about the run (its ``notes()``, e.g. stream commands not sent)."""

    def __post_init__(self) -> None:
        if self.n_ticks < 0:
            self.n_ticks = len(self.data)

    @property
    def window(self) -> bool:
        """The run was longer than the kept window: ``data`` and the metrics cover its end."""
        return self.n_ticks > len(self.data)

    @property
    def ticks(self) -> dict[str, np.ndarray]:
        """Column views by field name (the same shape as ``read_log(...).ticks``)."""
        return {f: self.data[:, i] for i, f in enumerate(self.fields)}

    @property
    def duration(self) -> float:
        """Tick time covered (s)."""
        return self.n_ticks * self.period

    @property
    def speed(self) -> float:
        """Tick time per wall time (× real time)."""
        return self.duration / self.wall if self.wall > 0 else math.nan

    def timing(self) -> dict[str, dict[str, float]]:
        """p50/p99/p99.9/max of each timing column (µs); push_us re-aligned to its own tick."""
        out = {}
        for name in TIMING_FIELDS:
            col = self.data[:, self.fields.index(name)]
            if name == "push_us":
                col = np.concatenate((col[1:], [self.last_push_us]))
                col = col[np.isfinite(col)]
            out[name] = percentiles(col)
        return out

    def metrics(self) -> RunMetrics:
        """Settle time, steady error, overshoot, u rms/max, chattering, time stuck (metrics)."""
        return run_metrics(self.ticks, self.x2d)

    def summary(self) -> list[str]:
        """The end-of-run summary, a few lines."""
        lines = [f"{self.status}: {self.message}"]
        if self.window:
            lines.append(f"(metrics and timing of the last {len(self.data)} ticks kept in "
                         "memory, [loop] keep; the log has every tick)")
        if len(self.data):
            m = self.metrics()
            settle = "not settled" if math.isnan(m.settle_time) else f"{m.settle_time:.3f} s"
            lines.append(f"x2d {self.x2d * 1e3:.2f} mm: settle (±0.5 mm) {settle}, steady error "
                         f"{m.steady_error * 1e3:.3f} mm, overshoot {m.overshoot * 1e3:.3f} mm, "
                         f"max |u| {m.u_max:.3f} N, u rms {m.u_rms:.3f} N, "
                         f"chattering {m.chattering:.1f} N/s, stuck {m.time_stuck:.2f} s")
        mode = CLOCK_WORDS[self.clock or ("realtime" if self.realtime else "lockstep")]
        lines.append(f"{self.n_ticks} ticks in {self.wall:.2f} s ({mode}, "
                     f"{self.speed:.1f}× real time); overruns {self.overruns}, missed ticks "
                     f"{self.missed}, clamped {self.clamped}")
        for name, p in self.timing().items():
            lines.append(f"  {name:<11} p50 {p['p50']:8.1f}  p99 {p['p99']:8.1f}  "
                         f"p99.9 {p['p99.9']:8.1f}  max {p['max']:8.1f} µs")
        lines += [f"driver: {note}" for note in self.driver_notes]
        if self.telemetry is not None:
            lines.append(self.telemetry.summary())
        return lines

    def summary_data(self) -> dict[str, Any]:
        """The summary as data (``ecp210 run --json``), SI units (s, m, N), timing in µs; NaN
        where a metric is undefined (a run that never settled)."""
        return {
            "status": self.status, "exit_code": self.exit_code, "message": self.message,
            "fault": ({"reason": self.fault_reason, "detail": self.fault_detail}
                      if self.fault_reason else None),
            "x2d": self.x2d, "ticks": self.n_ticks, "duration": self.duration,
            "clock": "real time" if self.realtime else "lockstep", "wall": self.wall,
            "speed": self.speed, "overruns": self.overruns, "missed": self.missed,
            "clamped": self.clamped, "window": len(self.data) if self.window else None,
            "metrics": self.metrics().to_dict() if len(self.data) else None,
            "timing_us": self.timing(), "rt": list(self.rt),
            "driver_notes": list(self.driver_notes),
            "telemetry": None if self.telemetry is None else {
                "written": self.telemetry.written, "dropped": self.telemetry.dropped,
                "events": self.telemetry.events, "sink_errors": list(self.telemetry.sink_errors),
                "failed": self.telemetry.failed},
        }


class Executive:
    """One run of the loop; see the module docstring. Counters ``i`` (ticks done) and ``data``
    may be read from another thread while it runs."""

    def __init__(self, config: Config, driver: Driver, controller: Controller,
                 safety: SafetySupervisor, telemetry: TelemetryPort | None, clock: Clock, *,
                 live: Live | None = None, handle_signals: bool = True,
                 apply_knobs: bool = True, changes: ChangeQueue | None = None) -> None:
        self.config = config
        """The configuration running now (a live change replaces it at a tick boundary)."""
        self.changes = changes
        if changes is not None:
            changes.executive = self
        self.driver = driver
        self.controller = controller
        self.telemetry = telemetry
        self.clock = clock
        self.live = live
        self.zero_note = "0 N written"
        self.driver_notes: list[str] = []
        """What the driver said at the end of the run (``notes()``)."""
        self.fault_logged = False
        """The latched fault has its ``fault`` event (a tick's trip logs it at once; a driver
        error or an exception out of the tick is logged once 0 N has been tried)."""
        """How the run left the rig, for the closing messages."""
        self.handle_signals = handle_signals
        self.apply_knobs = apply_knobs
        self.fields = TICK_BASE_FIELDS + tuple(controller.fields)
        self.period = config.loop.period
        if not math.isclose(clock.period, self.period, rel_tol=1e-12):
            raise ValueError(f"clock period {clock.period!r} s != [loop] period "
                             f"{self.period!r} s")
        self.n_ticks = max(1, round(config.loop.duration / self.period))
        self.kept = min(self.n_ticks, max(1, round(config.loop.keep / self.period)))
        """Rows of the ring of recent records (the whole run when it is shorter)."""
        self.safety = safety
        self._row = struct.Struct(f"<{len(self.fields)}d")
        self._buf = mmap.mmap(-1, self.kept * self._row.size)  # zero pages, mapped on use
        self.data = np.frombuffer(self._buf, dtype="<f8").reshape(self.kept, len(self.fields))
        self.i = 0
        self.t = 0.0
        self.signal = 0
        """The first stop signal received (``ecp210.rig.signals.STOP_SIGNALS``; 0: none)."""
        self.stopping = False
        self._last_push_us = math.nan
        self.overruns = self.missed = 0
        self._stats: TelemetryStats | None = None
        self._old_handlers: dict[int, object] = {}
        self._in_order = False
        """The wrapped ring has been rotated into tick order (:meth:`recent`, after the run)."""

    # -- signals -------------------------------------------------------------------------------

    def _on_signal(self, signum: int, frame: object) -> None:
        """The first stop signal ends the run at the next tick; a second one during the
        ticks leaves them at once (the loop may be stuck in a read); during the shutdown every
        signal is ignored: 0 N, the telemetry thread's last chunk and the file's end are
        written in one uninterrupted sequence, however many signals arrive."""
        if self.stopping:
            return
        if self.signal:
            raise KeyboardInterrupt
        self.signal = signum

    def _install_signals(self) -> None:
        if self.handle_signals and threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._old_handlers[sig] = signal.signal(sig, self._on_signal)
            if signum := take_over():  # a start-up signal a callback swallowed
                self._on_signal(signum, None)

    def _restore_signals(self) -> None:
        while self._old_handlers:
            sig, old = self._old_handlers.popitem()
            signal.signal(sig, old)

    # -- the run -------------------------------------------------------------------------------

    def run(self) -> RunResult:
        """Run to the end of ``[loop] duration``, a fault or a signal; always 0 N and closed."""
        tel, rt = self.telemetry, RtState()
        wall = 0.0
        error = ""
        try:
            self._install_signals()
            if tel is not None:
                tel.start()
            if self.live is not None:
                self.live.start(self)  # its thread starts before SCHED_FIFO: it does not inherit
            if self.apply_knobs:
                rt = apply_rt(self.config.loop, realtime=self.clock.realtime)
            mode = CLOCK_WORDS[clock_name(self.clock)]
            start = (f"{self.driver.url} {self.controller.name} {mode} {1 / self.period:g} Hz; "
                     f"{rt.summary()}")
            if tel is not None:
                tel.event(0.0, "start", start)
            if self.live is not None:
                self.live.note(f"start: {start}")
            for warning in self.config.warnings():
                if tel is not None:
                    tel.event(0.0, "warning", warning)
                if self.live is not None:
                    self.live.note(f"WARNING: {warning}")
            if not self.driver.lockstep:
                self._settle_link()
                self.driver.write(0.0)
            w0 = time.perf_counter()
            try:
                self._ticks()
            finally:
                wall = time.perf_counter() - w0
        except DriverError as exc:
            self.safety.trip("driver", str(exc))
        except Ecp210Error as exc:
            self.safety.trip("exception", f"{type(exc).__name__}: {exc}")
        except KeyboardInterrupt:
            if not self.signal:  # not our second signal: the caller's Ctrl-C, after shutdown
                if tel is not None:
                    tel.event(self.t, "error", "KeyboardInterrupt; 0 N written")
                raise
        except BaseException as exc:
            if tel is not None:
                tel.event(self.t, "error", f"{type(exc).__name__}: {exc}; 0 N written")
            raise
        finally:
            error = self._shutdown(rt)
        return self._result(rt, wall, error)

    def _settle_link(self, tries: int = 50) -> None:
        """Read until a read returns within a quarter period (at most ``tries``), before the
        first command arms the rig's watchdog: it checks the link, drains samples queued
        during the setup, and lets a real-time SIL plant catch up with the setup time."""
        read, timeout = self.driver.read, self.config.driver.read_timeout
        for _ in range(tries):
            a = time.perf_counter()
            read(timeout)
            if time.perf_counter() - a < 0.25 * self.period:
                return

    def _ticks(self) -> None:
        """The hot path; locals only, no I/O, no allocation beyond the record tuple."""
        clock, safety = self.clock, self.safety
        store, buf, row_size = self._row.pack_into, self._buf, self._row.size
        ring_end = self.kept * row_size
        at = 0
        read, write, step = self.driver.read, self.driver.write, self.controller.step
        reset, filt, wait = self.controller.reset, safety.filter, clock.wait_next
        tel = self.telemetry
        inbox = self.changes.inbox if self.changes is not None else ()
        push = tel.push if tel is not None else _discard
        event = tel.event if tel is not None else _discard
        mono = time.monotonic_ns
        timeout = self.config.driver.read_timeout
        n = self.n_ticks
        pending_reset = True
        overruns = 0
        push_us = math.nan
        i = 0
        missed = 0
        clock.start()
        h0 = mono()
        while not self.signal:
            t = wait()
            k = clock.k
            if k >= n:
                break
            a = mono()
            sample = read(timeout)
            b = mono()
            if pending_reset:
                reset(sample)
                pending_reset = False
            if inbox:
                self._apply(inbox, k, t, event)  # type: ignore[arg-type]
            u_cmd, signals, v1, v2 = step(t, sample)
            u = filt(sample, u_cmd, signals, v1, v2, clock.behind)
            c = mono()
            write(u)
            d = mono()
            rec = TickBase(seq=k, t=t, x1=sample.x1, x2=sample.x2, u_cmd=u_cmd, u=u,
                           fault=float(safety.code), late_us=clock.late_ns * 1e-3,
                           read_us=(b - a) * 1e-3, compute_us=(c - b) * 1e-3,
                           write_us=(d - c) * 1e-3, push_us=push_us, rig_t=sample.t,
                           host_us=(a - h0) * 1e-3) + signals
            store(buf, at, *rec)  # first: the push then packs a warm record
            at += row_size
            if at == ring_end:
                at = 0
            e = mono()
            push(rec)
            push_us = (mono() - e) * 1e-3
            i += 1
            self.i = i
            self.t = t
            if clock.overruns != overruns:
                # the executive's counters are of the ticks that ran: the wait for tick n
                # (past the end) may find its deadline passed too, but no tick follows it
                overruns = self.overruns = clock.overruns
                missed = self.missed = clock.missed_total
                event(t, "overrun", f"tick {k}: the previous tick ended "
                      f"{clock.overrun_ns * 1e-3:.0f} µs past the next deadline; "
                      f"{clock.missed} ticks missed, started {clock.late_ns * 1e-3:.0f} µs late")
            elif clock.missed_total != missed:
                # the hardware clock also misses ticks without an overrun: samples lost
                missed = self.missed = clock.missed_total
                event(t, "missed", f"tick {k}: {clock.missed} samples before it never arrived "
                      f"(lost, late or skipped); {missed} in all")
            if tel is not None and tel.failed:
                safety.trip("log", f"the log failed: {tel.failed}")
            if safety.code:
                event(t, "fault", f"{safety.reason}: {safety.detail}; 0 N written")
                self.fault_logged = True
                break
        self._last_push_us = push_us

    def _apply(self, inbox: deque[Change], k: int, t: float,
               event: Callable[[float, str, str], None]) -> None:
        """Apply every change waiting, in order, each as one group, at tick ``k``."""
        changes = self.changes
        assert changes is not None
        while inbox:
            change = inbox.popleft()
            if change.controller is not None:
                change.controller(t)
            if change.safety is not None:
                self.safety.settings = change.safety
            self.config = changes.config = change.config
            event(t, "set", f'{{"tick": {k}, "t": {t!r}, {change.text}')
            changes.applied.append((change.id, k, t))

    def _shutdown(self, rt: RtState) -> str:
        """0 N and close the driver at once (a slow clean-up must not trip the rig's
        watchdog first), then undo the knobs and close telemetry; the signal handlers are put
        back last, so no signal interrupts any of it. Returns what failed."""
        self.stopping = True
        if self.changes is not None:
            self.changes.closed = True
        problems = []
        driver = self.driver
        try:
            driver.write(0.0)
            zero = True
        except Exception as exc:  # close() below tries 0 N once more
            zero = False
            problems.append(f"writing 0 N failed: {exc}")
        try:
            driver.close()
            zero = True  # close() raises when it cannot command 0 N
        except Exception as exc:  # reported in the result
            problems.append(f"closing {driver.url} failed: {exc}")
        self.zero_note = "0 N written" if zero else "0 N could NOT be written"
        notes = getattr(driver, "notes", None)  # optional in the Driver protocol
        self.driver_notes = notes() if notes is not None else []
        rt.restore()
        if self.live is not None:
            self.live.stop()
        if self.telemetry is not None:
            s = self.safety
            if s.faulted and not self.fault_logged:
                self.telemetry.event(self.t, "fault", f"{s.reason}: {s.detail}; "
                                     f"{self.zero_note}")
                self.fault_logged = True
            report = self.changes.report if self.changes is not None else None
            if report is not None:
                self.telemetry.event(self.t, "control", report())
            for note in self.driver_notes:
                self.telemetry.event(self.t, "warning", f"driver: {note}")
            status, code = self._status()
            self.telemetry.event(self.t, "stop", f"{status} (exit {code}); {self.zero_note}"
                                 + "".join(f"; {p}" for p in problems))
            self._stats = self.telemetry.close()
        self._restore_signals()
        return "; ".join(problems)

    def _status(self) -> tuple[str, int]:
        if self.safety.faulted:
            return "fault", EXIT_FAULT
        if self.signal:
            return signal.Signals(self.signal).name.lower(), 128 + self.signal
        return "completed", EXIT_OK

    def _result(self, rt: RtState, wall: float, error: str) -> RunResult:
        status, code = self._status()
        s = self.safety
        if status == "fault":
            rig = self.driver.rig_fault if s.reason == "rig-tripped" else ""
            why = f" (the rig says: {rig})" if rig else ""
            message = (f"fault {s.reason} at t = {self.t:.3f} s: {s.detail}{why}; "
                       f"{self.zero_note}{self._watchdog_hint()}")
        elif status == "completed":
            message = f"{self.i} ticks, {self.i * self.period:.3f} s"
        else:
            message = f"stopped by {status.upper()} at t = {self.t:.3f} s; {self.zero_note}"
        if error:
            message += f"; {error}"
            code = code or EXIT_FAULT
        st = self._stats
        if st is not None and st.failed and s.reason != "log":  # failed while finishing
            message += f"; the log failed: {st.failed}"
            code = code or EXIT_FAULT
        elif st is not None and st.sink_errors and not st.failed:  # a live view, say: the run
            message += "".join(f"; sink failed: {e}" for e in st.sink_errors)  # went on
            code = code or EXIT_FAULT
        x2d = self.config.controller.x2d
        ref = getattr(self.controller, "reference", None)
        if self.config.reference.profile.strip() and ref is not None:
            x2d = ref.final.x2d  # the metrics of the summary: to where the profile ends
        return RunResult(
            exit_code=code, status=status, message=message, fields=self.fields,
            data=self.recent(), period=self.period, x2d=x2d,
            realtime=self.clock.realtime, clock=clock_name(self.clock), fault_reason=s.reason,
            fault_detail=s.detail, overruns=self.overruns, missed=self.missed, clamped=s.clamped,
            last_push_us=self._last_push_us, wall=wall, rt=[str(k) for k in rt.knobs],
            telemetry=self._stats, n_ticks=self.i, driver_notes=self.driver_notes)

    def _watchdog_hint(self) -> str:
        """For a trip of the rig's watchdog: how long the host stalled before it (the gap
        between the reads of the last two ticks), against which limit, and what to set."""
        if (self.safety.reason != "rig-tripped" or "WATCHDOG" not in self.safety.detail
                or self.i < 2):
            return ""
        prev, last = self.recent()[-2:]
        host, seq = self.fields.index("host_us"), self.fields.index("seq")
        stall = (last[host] - prev[host]) * 1e-3
        limit = self.config.driver.watchdog * 1e3
        if self.driver.url.startswith("sim:"):
            todo = ("a real-time SIL run on a busy PC: raise [driver] watchdog (e.g. 0.5 s), "
                    "[loop] max_missed and [safety] stale_ticks (docs/live.md, 'Limits')")
        else:
            todo = ("on hardware the watchdog is what stops the rig when the host stops: find "
                    "the stall (docs/hardware.md, 'Limits'); raise [driver] watchdog only "
                    "within what the rig can travel at full force in that time")
        return (f"; the host stalled {stall:.0f} ms between ticks {prev[seq]:.0f} and "
                f"{last[seq]:.0f} against the rig's watchdog of {limit:g} ms ([driver] "
                f"watchdog); {todo}")

    def recent(self) -> np.ndarray:
        """The kept records in tick order: once the ring has wrapped, it is rotated in place
        (the run is over: no tick writes it any more), so the summary costs no second copy
        of the window (77 MB for the default 300 s)."""
        i, kept = self.i, self.kept
        if i <= kept:
            return self.data[:i]
        if not self._in_order:
            rotate_rows(self.data, i % kept)
            self._in_order = True
        return self.data

    def last(self) -> np.ndarray | None:
        """The latest record (a view), None before the first tick."""
        if not self.i:
            return None
        return self.data[-1] if self._in_order else self.data[(self.i - 1) % self.kept]


def rotate_rows(a: np.ndarray, d: int, chunk: int = 4096) -> None:
    """Rotate the rows of ``a`` in place so that row ``d`` comes first (``a[d:]`` then
    ``a[:d]``), by block swaps (Gries-Mills) through a buffer of at most ``chunk`` rows."""
    n = len(a)
    d %= n
    if not d:
        return
    left, right = d, n - d  # the two blocks still to put in order: a[d-left:d], a[d:d+right]

    def swap(p: int, q: int, m: int) -> None:
        for k in range(0, m, chunk):
            c = min(chunk, m - k)
            tmp = a[p + k:p + k + c].copy()
            a[p + k:p + k + c] = a[q + k:q + k + c]
            a[q + k:q + k + c] = tmp

    while left != right:
        if left < right:
            swap(d - left, d + right - left, left)
            right -= left
        else:
            swap(d - left, d, right)
            left -= right
    swap(d - left, d, left)


def _discard(*args: object) -> None:
    """Stands in for the telemetry when a run has none."""
