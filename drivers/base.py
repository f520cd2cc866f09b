"""What the loop depends on: the :class:`Driver` protocol, and :class:`DriverBase` that every
backend derives from, in the manner of python-can's ``BusABC``.

A backend implements the ``_*_internal`` methods in **rig units** (encoder counts, DAC counts,
rig time in seconds); the public :meth:`DriverBase.read` / :meth:`DriverBase.write` check the
values, keep the error counters, time the calls and convert to SI units with the scales of the
rig's INFO (a scale the rig reports as 0 is taken from :class:`DriverSettings`).

Error policy of :meth:`DriverBase.read`: an isolated miss (timeout, bad frame) returns the previous
sample again with :attr:`Status.STALE` set and its ``seq`` unchanged, so the safety supervisor sees
stale data; before the first sample, with none to repeat, it reads again; ``max_errors`` misses
in a row raise :class:`DriverTimeoutError` with the error counters. A lost connection raises
:class:`DriverError` at once, naming the port.

Every value of the rig's INFO is checked in :meth:`DriverBase.open` (:func:`check_info`): a
non-finite, negative or absurd scale, limit or watchdog is a one-line
:class:`~ecp210.errors.DriverInitializationError` naming the field, and the rig is sent 0 N with
the amplifier disabled. Commands are capped to the force limit, which fits an int16 DAC count by
construction, so no force can overflow the wire format.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntFlag
from typing import Any, ClassVar, NamedTuple, Protocol

import numpy as np

from ecp210.drivers.protocol import COUNTS_MAX, SCALES_RANGE, clip_counts
from ecp210.drivers.settings import DriverSettings
from ecp210.errors import (
    DriverConfigError,
    DriverError,
    DriverInitializationError,
    DriverTimeoutError,
    Ecp210Error,
    InvalidForceError,
)
from ecp210.jit import kernel
from ecp210.sample import Sample


class Status(IntFlag):
    """Status bits of a sample. Bits 0-7 travel on the wire (``docs/protocol.md``); bits 8+ are
    added by the host driver."""

    ENABLED = 0x01
    """Amplifier enabled: the rig obeys the force of the commands."""
    WATCHDOG = 0x02
    """Rig-side watchdog tripped (no valid command for the watchdog period): 0 N, latched until a
    command with ``enable = 0`` re-arms the rig."""
    LIMIT = 0x04
    """A travel limit switch is active (either cart)."""
    SATURATED = 0x08
    """The last command exceeded the rig's force limit and was clipped."""
    ESTOP = 0x10
    """Emergency stop input open: amplifier off."""
    FAULT = 0x20
    """The rig latched a fault (a FAULT frame says why): 0 N until re-armed."""
    STALE = 0x100
    """Host side: no fresh sample arrived this tick; the previous one is repeated."""
    CMD_LOST = 0x200
    """Host side: the rig's last obeyed command is not the last one sent."""

    TRIPPED = 0x02 | 0x10 | 0x20
    """WATCHDOG | ESTOP | FAULT: any of these means the rig is applying 0 N whatever is
    commanded."""


@dataclass(frozen=True)
class RigInfo:
    """What the rig reports in its INFO frame (or what the sim backend is configured with)."""

    protocol: int
    """Wire protocol version (``protocol.PROTOCOL_VERSION``; 0 for the in-process sim)."""
    counts_per_m1: float
    """Cart 1 encoder scale (counts/m); positive counts = positive x1."""
    counts_per_m2: float
    """Cart 2 encoder scale (counts/m)."""
    newtons_per_count: float
    """DAC scale (N per count); positive counts push cart 1 towards positive x1."""
    force_limit: float
    """Largest force the rig applies (N); commands beyond are clipped."""
    watchdog: float
    """Rig-side watchdog period (s) in force for this session."""
    name: str = ""
    """Rig / firmware identification."""

    def to_dict(self) -> dict[str, Any]:
        """Plain dict, for the log's config record."""
        return dataclasses.asdict(self)


COUNTS_PER_M_RANGE = SCALES_RANGE
"""Encoder scales accepted from a rig (counts/m; 0 = not calibrated): coarser than 1 mm or
finer than 1 nm per count is a corrupt INFO, not an encoder (what a v3 box stores)."""
FORCE_LIMIT_MAX = 1e3
"""Largest force limit accepted from a rig (N); the ECP 210's motor gives a few tens."""
WATCHDOG_MAX = 10.0
"""Longest rig watchdog period accepted (s), as for ``[driver] watchdog``."""
NAME_MAX = 16
"""Longest rig name (characters), as the serial INFO carries it."""


def _value(url: str, info: RigInfo, field: str, ok: Callable[[float], bool],
           allowed: str) -> float:
    """``info.field`` as a float if it is a finite number that satisfies ``ok``, else a one-line
    DriverInitializationError naming the field and what is ``allowed``."""
    value = getattr(info, field)
    if isinstance(value, bool) or not isinstance(value, int | float) \
            or not math.isfinite(value) or not ok(value):
        raise DriverInitializationError(f"{url}: rig reports {field} = {value!r}; "
                                        f"allowed: {allowed}")
    return float(value)


def check_info(url: str, info: RigInfo, fallback: DriverSettings) -> RigInfo:
    """The rig's INFO with its scales in force (a scale of 0 taken from ``fallback``), or a
    one-line DriverInitializationError naming the first field that is not acceptable.

    Parameters
    ----------
    url
        The driver URL, quoted in the error.
    info
        What the rig reported.
    fallback
        The host's scales for a rig that reports 0 (not calibrated).
    """
    if isinstance(info.protocol, bool) or not isinstance(info.protocol, int) \
            or not 0 <= info.protocol <= 0xFFFF:
        raise DriverInitializationError(f"{url}: rig reports protocol version "
                                        f"{info.protocol!r}; allowed: an integer 0-65535")
    name = info.name
    if not isinstance(name, str) or len(name) > NAME_MAX or not name.isprintable() \
            or "\ufffd" in name:
        raise DriverInitializationError(f"{url}: rig reports name {name!r}; allowed: up to "
                                        f"{NAME_MAX} printable UTF-8 characters")
    lo, hi = COUNTS_PER_M_RANGE
    cpm = [_value(url, info, field, lambda v: v == 0.0 or lo <= v <= hi,
                  f"0 (not calibrated) or {lo:g}-{hi:g}") or own
           for field, own in (("counts_per_m1", fallback.counts_per_m1),
                              ("counts_per_m2", fallback.counts_per_m2))]
    limit = _value(url, info, "force_limit", lambda v: 0.0 < v <= FORCE_LIMIT_MAX,
                   f"> 0 and <= {FORCE_LIMIT_MAX:g} N")
    npc = _value(url, info, "newtons_per_count", lambda v: v >= 0.0,
                 "0 (not calibrated) or > 0") or fallback.newtons_per_count
    counts = limit / npc
    if not (counts >= 1.0 and round(counts) <= COUNTS_MAX):
        raise DriverInitializationError(
            f"{url}: newtons_per_count = {npc!r} puts the force limit {limit:g} N at "
            f"{counts:.4g} DAC counts; allowed: {limit / COUNTS_MAX:.4g} to {limit:g} N/count "
            f"(1 to {COUNTS_MAX} counts, an int16 command)")
    watchdog = _value(url, info, "watchdog", lambda v: 0.0 < v <= WATCHDOG_MAX,
                      f"> 0 and <= {WATCHDOG_MAX:g} s")
    return dataclasses.replace(info, counts_per_m1=cpm[0], counts_per_m2=cpm[1],
                               newtons_per_count=npc, force_limit=limit, watchdog=watchdog)


class RawSample(NamedTuple):
    """A sample in rig units, as a backend's ``_read_internal`` returns it."""

    seq: int
    t: float
    """Rig time (s), unwrapped."""
    enc1: int
    enc2: int
    status: int


@dataclass
class DriverStats:
    """Counters of one driver session (read them any time; they never reset)."""

    reads: int = 0
    writes: int = 0
    timeouts: int = 0
    crc_errors: int = 0
    protocol_errors: int = 0
    seq_gaps: int = 0
    """Samples answering an older request (late) plus commands the rig did not see."""
    clipped: int = 0
    """Commands clipped at the rig's force limit."""
    write_drops: int = 0
    """Commands that could not be handed to the port (its buffer was full)."""
    lost: int = 0
    """Box-timed samples (v2 stream) that never reached the loop: gaps in the box's counter
    plus queued ones skipped to catch up."""
    cmd_repeats: int = 0
    """Commands not sent in stream mode: the box's sample they would answer had been answered
    already (a read found no new sample; ``ecp210.drivers.boxsession``)."""
    consecutive: int = 0
    """Current run of failed reads."""
    read_max: float = 0.0
    """Longest ``read`` call (s)."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class Driver(Protocol):
    """What the loop needs of a rig connection."""

    url: str
    lockstep: bool
    """True: each ``write`` advances virtual time by one period and ``read`` never blocks."""
    info: RigInfo | None
    rig_fault: str
    """Why the rig last said it latched a fault (its FAULT frame), e.g. ``"estop: emergency
    stop pressed"``; ``""`` if it never did."""

    def open(self) -> RigInfo:
        """Connect and handshake; returns the rig's description."""

    def read(self, timeout: float | None = None) -> Sample:
        """The freshest sample, in SI units."""

    def write(self, force_n: float) -> None:
        """Command the force (N) on cart 1, held until the next write."""

    def close(self) -> None:
        """Command 0 N, disable, release the connection; safe to call twice."""

    # optional: ``notes() -> list[str]``, lines for the run's log and summary
    # (:meth:`DriverBase.notes`)

    def __enter__(self) -> Driver: ...

    def __exit__(self, *exc: object) -> None: ...


@kernel
def dac_counts(force_n: float, npc: float, lim: float) -> float:
    """The command of a finite force (N) in DAC counts of ``npc`` N: the nearest count (ties
    to even), clipped to ``±lim`` (``lim <= COUNTS_MAX``: an int16 on the wire)."""
    x = force_n / npc  # may be inf for a huge finite force
    if -lim - 0.5 < x < lim + 0.5:
        return np.rint(x)  # within [-lim, lim]
    return lim if x > 0 else -lim


def host_scales(info: RigInfo) -> tuple[float, float, float, int]:
    """The host's scales for a rig that reported ``info``: metres per count of each encoder,
    newtons per DAC count, and the largest DAC count written (the box's own clip,
    :func:`~ecp210.drivers.protocol.clip_counts`)."""
    npc = info.newtons_per_count
    return (1.0 / info.counts_per_m1, 1.0 / info.counts_per_m2, npc,
            clip_counts(info.force_limit, npc))


class DriverBase(ABC):
    """Base of every backend: checking, error counting, timing and units around the internals."""

    scheme: ClassVar[str] = ""
    url_form: ClassVar[str] = ""
    """The expected URL shape, quoted in error messages."""
    options: ClassVar[dict[str, str]] = {}
    """URL query options accepted by this backend -> one-line description."""
    checks_options: ClassVar[bool] = False
    """True: ``from_url`` checks the query itself (the options ``can://`` takes depend on
    the python-can interface); else ``open_driver`` refuses any option not in :attr:`options`."""
    backend_options: ClassVar[tuple[str, ...]] = ()
    """Keywords of ``open_driver`` that only this backend takes (``sim://``: plant, lockstep)."""
    lockstep: bool = False
    calibrates: ClassVar[bool] = False
    """The backend can zero the encoders and store the encoder scales in the box at open
    (``[driver] zero_on_open``, ``store_scales``: protocol 3); ``open_driver`` refuses the
    settings for one that cannot."""
    clocks: tuple[str, ...] = ("realtime",)
    """Loop clocks this driver can pace (``[loop] clock``): ``"hardware"`` when it offers
    ``wait_sample(timeout, newest) -> (RawSample, arrival ns) | None``, blocking until the
    hardware's next sample (``ecp210.rig.clock.HardwareClock``)."""

    _closed: bool = True  # class default: nothing to release until open() succeeds

    def __init__(self, url: str, settings: DriverSettings | None = None,
                 period: float = 1e-3) -> None:
        if not (math.isfinite(period) and period > 0.0):
            raise ValueError(f"period = {period!r}: must be a finite number > 0 (s)")
        self.url = url
        self.settings = settings if settings is not None else DriverSettings()
        self.period = period
        self.info: RigInfo | None = None
        self.rig_fault = ""
        self.stats = DriverStats()
        self._last: Sample | None = None
        self._m1 = self._m2 = 1.0
        self._npc = 1.0
        self._limit = 0.0
        self._max_counts = 0
        self.zeroed: tuple[int, int] | None = None
        """The counts the box took off each encoder at open (``[driver] zero_on_open``: the
        carts' positions from its previous zero); None when it did not zero."""

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.url} {'closed' if self._closed else 'open'}>"

    # -- lifecycle ---------------------------------------------------------------------------

    def open(self) -> RigInfo:
        """Connect and handshake (idempotent); scales come from the rig's INFO.

        Raises
        ------
        DriverInitializationError
            The rig cannot be reached or handshaken, or its INFO is not acceptable
            (:func:`check_info`); in the last case it has been sent 0 N, disabled.
        DriverConfigError
            The control period is not shorter than the rig's watchdog.
        """
        if self.info is not None and not self._closed:
            return self.info
        try:
            raw = self._open_internal()
        except Ecp210Error:
            raise
        except Exception as exc:  # a library's surprise during the handshake: still one line
            raise DriverInitializationError(
                f"{self.url}: open failed: {type(exc).__name__}: {exc}") from exc
        self._closed = False
        try:
            info = check_info(self.url, raw, self.settings)
            if self.period >= info.watchdog:
                raise DriverConfigError(
                    f"{self.url}: control period {self.period:g} s ([loop] rate "
                    f"{1.0 / self.period:g} Hz) is not shorter than the rig watchdog "
                    f"{info.watchdog:g} s ([driver] watchdog); the rig would trip every tick")
        except BaseException:
            with contextlib.suppress(DriverError):  # the reason to report is the first one
                self.close()
            raise
        self._m1, self._m2, self._npc, self._max_counts = host_scales(info)
        self._limit = info.force_limit
        dac_counts(0.0, self._npc, self._max_counts)  # loaded now, not by the first write
        self.info = info
        return info

    def close(self) -> None:
        """Command 0 N with the amplifier disabled, then release; safe to call twice.

        If the 0 N command cannot be sent, the connection is still released and the error is
        raised, saying so.
        """
        if self._closed:
            return
        self._closed = True
        try:
            self._write_internal(0, False)
        except OSError as exc:
            raise DriverError(f"{self.url}: could not command 0 N on close: {exc}") from exc
        finally:
            self._close_internal()

    def __enter__(self) -> DriverBase:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if not self._closed:
            warnings.warn(f"{self!r} was never closed", ResourceWarning, stacklevel=2)
            with contextlib.suppress(Exception):  # best effort in a finaliser
                self.close()

    # -- hot path ----------------------------------------------------------------------------

    def read(self, timeout: float | None = None) -> Sample:
        """The freshest sample in SI units; see the module docstring for the error policy."""
        if self._closed:
            raise DriverError(f"{self.url}: driver is not open (call open() or use 'with')")
        wait = self.settings.read_timeout if timeout is None else timeout
        st = self.stats
        while True:
            t0 = time.perf_counter()
            raw = self._read_internal(wait)
            st.reads += 1
            dt = time.perf_counter() - t0
            if dt > st.read_max:
                st.read_max = dt
            if raw is not None:
                break
            if (stale := self._miss()) is not None:
                return stale  # else no sample to repeat yet: read again
        st.consecutive = 0
        seq, t, enc1, enc2, status = raw
        s = Sample(seq, t, enc1 * self._m1, enc2 * self._m2, int(status))
        self._last = s
        return s

    def _miss(self) -> Sample | None:
        st = self.stats
        st.consecutive += 1
        if st.consecutive >= self.settings.max_errors:
            raise DriverTimeoutError(
                f"{self.url}: no valid sample in {st.consecutive} reads in a row (so far: "
                f"{st.timeouts} timeouts, {st.crc_errors} CRC errors, {st.protocol_errors} "
                f"bad frames, {st.seq_gaps} late or lost)")
        last = self._last  # None before the first sample: nothing to repeat
        return None if last is None else last._replace(status=int(last.status | Status.STALE))

    def note_error(self, kind: str) -> None:
        """Backends call this for each problem: ``crc``, ``protocol``, ``gap``, ``timeout`` or
        ``write`` (a command not sent)."""
        st = self.stats
        if kind == "crc":
            st.crc_errors += 1
        elif kind == "gap":
            st.seq_gaps += 1
        elif kind == "timeout":
            st.timeouts += 1
        elif kind == "write":
            st.write_drops += 1
        else:
            st.protocol_errors += 1

    def write(self, force_n: float) -> None:
        """Command ``force_n`` (N); non-finite -> 0 N is written and InvalidForceError raised."""
        if self._closed:
            raise DriverError(f"{self.url}: driver is not open (call open() or use 'with')")
        self.stats.writes += 1
        if not math.isfinite(force_n):
            self._write_internal(0, True)
            raise InvalidForceError(f"{self.url}: commanded force {force_n!r} is not finite; "
                                    "wrote 0 N")
        counts = dac_counts(force_n, self._npc, self._max_counts)
        if not abs(force_n / self._npc) < self._max_counts + 0.5:
            self.stats.clipped += 1
        self._write_internal(int(counts), True)

    def notes(self) -> list[str]:
        """What the run's log and summary should say about this session (one line each; the
        loop asks at the end of a run)."""
        out = []
        if self.zeroed is not None:
            z1, z2 = self.zeroed
            out.append(f"encoders zeroed at open: cart 1 was at {z1 * self._m1:.6g} m, cart 2 "
                       f"at {z2 * self._m2:.6g} m from the box's previous zero")
        n = self.stats.cmd_repeats
        if n:
            out.append(f"{n} commands not sent: the box's sample each would answer had its "
                       "command already (no new sample came in time: the host stalled or the "
                       "box fell silent); the box held its force")
        return out

    def rearm(self) -> None:
        """Clear a latched watchdog/fault: send 0 N with ``enable = 0``; the next write enables."""
        if self._closed:
            raise DriverError(f"{self.url}: driver is not open (call open() or use 'with')")
        self._write_internal(0, False)

    # -- backend -----------------------------------------------------------------------------

    @classmethod
    @abstractmethod
    def from_url(cls, url: str, location: str, options: dict[str, str], *,
                 settings: DriverSettings, period: float, **backend_options: Any) -> DriverBase:
        """Build from a URL split by ``open_driver`` (common options already applied;
        ``backend_options`` already checked against :attr:`backend_options`)."""

    @abstractmethod
    def _open_internal(self) -> RigInfo:
        """Acquire the connection and handshake; raise DriverInitializationError on failure."""

    @abstractmethod
    def _read_internal(self, timeout: float) -> RawSample | None:
        """The fresh sample in rig units, or None after ``timeout`` s (call note_error)."""

    @abstractmethod
    def _write_internal(self, counts: int, enable: bool) -> None:
        """Send a command of ``counts`` DAC counts."""

    @abstractmethod
    def _close_internal(self) -> None:
        """Release the connection (never raises)."""
