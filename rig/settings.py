"""Sections ``[loop]``, ``[safety]``, ``[log]`` and ``[sweep]`` of the configuration."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ecp210.errors import ConfigError
from ecp210.settings import (
    Check,
    Settings,
    boolean,
    bounds,
    choice,
    integer,
    param,
    positive,
    real,
    rule,
    text,
)
from ecp210.sim.settings import MAX_DELAY

RERUN_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")
"""The address forms of a Rerun server (``[log] rerun = "connect"``)."""

MAX_DURATION = 1e9
"""Longest run (s, ~32 years): tick times ``k * period`` keep sub-µs resolution in float64."""

MAX_QUEUE = 1 << 22
"""Largest telemetry buffer (records): 4 M rows of ~40 float64 fields map ~1.3 GB."""


@dataclass(frozen=True)
class LoopSettings(Settings):
    """Section ``[loop]``: rate, clock and real-time knobs of the executive."""

    rate: float = param(1000.0, real(10.0, 20_000.0), "control rate", "Hz")
    duration: float = param(10.0, real(0.0, MAX_DURATION, lo_open=True),
                            "run length (at least one period)", "s")
    clock: str = param("auto", choice("auto", "lockstep", "realtime", "hardware"),
                       "auto = lockstep for sim://, the hardware's sample clock for a driver "
                       "that offers one (serial://...?stream=1), else real time")
    overrun: str = param("skip", choice("skip", "catch-up"),
                         "skip keeps the phase and counts missed ticks; catch-up runs them late")
    max_missed: int = param(20, integer(1), "consecutive missed ticks that trip a fault")
    spin: float = param(150e-6, real(0.0, 1e-3), "busy-wait the last part of each period", "s")
    hold: float = param(500e-6, real(0.0, 0.05), "sleep holding the GIL this long before each "
                        "deadline, so the telemetry thread cannot delay the tick (0 = off; "
                        "else >= spin and < the period)", "s")
    priority: int = param(80, integer(0, 99), "SCHED_FIFO priority (0 = leave the scheduler)")
    helper_priority: int = param(1, integer(0, 98), "SCHED_FIFO priority of the other Python "
                                 "threads (telemetry) while the loop runs, below `priority` "
                                 "(0 = leave them)")
    cpu: int = param(-1, integer(-1), "pin the loop thread to this CPU (-1 = no affinity); "
                     "the Rerun writer process then keeps to the other CPUs")
    mlock: bool = param(True, boolean(), "mlockall(MCL_CURRENT | MCL_FUTURE) when permitted")
    gc: str = param("freeze", choice("freeze", "disable", "keep"), "garbage collector in the run")
    timer_slack: int = param(1, integer(0), "prctl timer slack (ns); 0 leaves it", "ns")
    require_rt: bool = param(False, boolean(), "fail when a real-time knob is not permitted")
    keep: float = param(300.0, real(1.0, 3600.0),
                        "tick records kept in memory for the end-of-run summary (the log has "
                        "every tick); a longer run's summary covers its last `keep` s", "s")
    switch_interval: float = param(5e-3, real(0.0, 0.1),
                                   "sys.setswitchinterval in real-time runs (0 leaves it): "
                                   "a short one lets the telemetry thread interrupt the tick "
                                   "(measured: compute p99 x3); `hold` covers the wake-up",
                                   "s")

    @property
    def period(self) -> float:
        """Nominal control period (s)."""
        return 1.0 / self.rate

    def validate(self) -> None:
        if self.duration < self.period:
            raise ConfigError(f"duration = {self.duration!r}: must be at least one period "
                              f"({self.period:g} s)")
        if self.spin >= self.period:
            raise ConfigError(f"spin = {self.spin!r}: must be < the period {self.period:g} s")
        if self.hold and not self.spin <= self.hold < self.period:
            raise ConfigError(f"hold = {self.hold!r}: must be 0 or in [spin = {self.spin:g}, "
                              f"period = {self.period:g}) s")


@dataclass(frozen=True)
class SafetySettings(Settings):
    """Section ``[safety]``: limits enforced between controller and driver; a trip is 0 N."""

    force_limit: float = param(10.0, positive(), "clamp of the commanded force", "N")
    x1_min: float = param(-0.04, real(), "cart 1 travel limit, low", "m")
    x1_max: float = param(0.06, real(), "cart 1 travel limit, high", "m")
    x2_min: float = param(-0.04, real(), "cart 2 travel limit, low", "m")
    x2_max: float = param(0.06, real(), "cart 2 travel limit, high", "m")
    dx_limit: float = param(0.03, positive(), "limit of |x1 - x2| (the backlash stud)", "m")
    v_limit: float = param(1.0, positive(), "limit of the observed velocities", "m/s")
    stale_ticks: int = param(5, integer(1), "ticks with an unchanged sample seq -> fault")

    def validate(self) -> None:
        for a in ("x1", "x2"):
            lo, hi = getattr(self, f"{a}_min"), getattr(self, f"{a}_max")
            if lo >= hi:
                raise ConfigError(f"{a}_min = {lo!r}: must be < {a}_max = {hi!r}")


@dataclass(frozen=True)
class LogSettings(Settings):
    """Section ``[log]``: MCAP file and Rerun streaming."""

    out: str = param("run.mcap", text(), "MCAP log file ('' = no log)")
    overwrite: bool = param(False, boolean(), "replace an existing log file (else the run is "
                            "refused before anything moves)")
    flush: float = param(0.25, real(0.01, 0.25), "close a chunk at least this often", "s")
    queue: int = param(1 << 16, integer(256, MAX_QUEUE), "telemetry hand-off buffer, records")
    batch: int = param(100, integer(1), "records per Rerun send_columns batch")
    rerun: str = param("off", choice("off", "spawn", "connect", "save"), "live Rerun sink")
    rerun_addr: str = param("", text(), "rerun+http://host:port/proxy for 'connect', "
                            "or the .rrd path for 'save'")
    zstd: bool = param(True, boolean(), "zstd chunk compression")
    chunk_size: int = param(1 << 20, integer(1024), "MCAP chunk size", "bytes")

    def validate(self) -> None:
        addr = self.rerun_addr
        if self.rerun == "save" and addr:
            p = Path(addr)
            if p.is_dir():
                raise ConfigError(f"rerun_addr = {addr!r}: a folder; 'save' needs the .rrd "
                                  "file's path")
            if not p.parent.is_dir():
                raise ConfigError(f"rerun_addr = {addr!r}: no folder {str(p.parent)!r} to "
                                  "save the .rrd in")
        if self.rerun == "connect" and addr and not addr.startswith(RERUN_SCHEMES):
            raise ConfigError(f"rerun_addr = {addr!r}: 'connect' needs a Rerun address "
                              f"starting with {', '.join(RERUN_SCHEMES)} "
                              "(rerun+http://127.0.0.1:9876/proxy)")



def axis(lo_min: float, hi_max: float = math.inf) -> Check:
    """``[]`` (not swept) or ``[lo, hi, points]``: ``lo_min <= lo <= hi <= hi_max``, points a
    whole number >= 1 (one point: the nominal value)."""
    allowed = (f"[] (not swept) or [lo, hi, points] with {lo_min:g} <= lo <= hi <= {hi_max:g} "
               f"and points a whole number >= 1")

    def number(x: Any) -> bool:
        return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)

    def check(v: Any) -> str | None:
        if isinstance(v, list | tuple) and not v:
            return None
        if not isinstance(v, list | tuple) or len(v) != 3 or not all(map(number, v)):
            return allowed
        lo, hi, n = v
        ok = lo_min <= lo <= hi <= hi_max and n == int(n) and n >= 1
        return None if ok else allowed

    bound = {"type": "number", **bounds(lo_min, hi_max)}
    points = {"type": "number", "minimum": 1, "multipleOf": 1}
    return rule(check, allowed, {"anyOf": [
        {"type": "array", "maxItems": 0},
        {"type": "array", "items": [bound, bound, points], "minItems": 3, "maxItems": 3}]})


@dataclass(frozen=True)
class SweepSettings(Settings):
    """Section ``[sweep]``: the scenario grid of ``ecp210 experiment sweep``, one axis per key
    (``[lo, hi, points]``, ``[]`` = not swept); factors multiply the configuration's plant
    value; the Coulomb factors are log-spaced, the others linear. Scenario ``i`` is the
    C-order index over the swept axes in the order below. The controller's ``[model]``
    never changes."""

    k: tuple = param((105.0, 375.0, 10), axis(0.0), "plant spring k", "N/m")
    fc: tuple = param((0.5, 2.0, 5), axis(1e-6), "factor on Fc1 and Fc2 (log-spaced)")
    fc1: tuple = param((), axis(1e-6), "factor on Fc1 (log-spaced)")
    fc2: tuple = param((), axis(1e-6), "factor on Fc2 (log-spaced)")
    w1: tuple = param((0.0, 0.3, 4), axis(-math.inf), "amplitude of the sine w1 (48)", "N")
    w1_omega: tuple = param((), axis(0.0), "angular frequency of the sine w1", "rad/s")
    m1: tuple = param((), axis(1e-3), "factor on the cart-1 mass")
    m2: tuple = param((0.8, 1.2, 5), axis(1e-3), "factor on the cart-2 mass")
    noise: tuple = param((), axis(0.0), "standard deviation of the encoder noise", "m")
    delay: tuple = param((), axis(0.0, MAX_DELAY), "actuation delay ([plant] delay)", "s")
    x2d: tuple = param((), axis(-math.inf), "setpoint of cart 2 ([controller] x2d, each "
                       "checked against [safety] as the scenario's configuration)", "m")

    def validate(self) -> None:
        if not any(getattr(self, f) for f in self.__dataclass_fields__):
            raise ConfigError("[sweep]: no axis is swept; give at least one [lo, hi, points]")
