"""Safety supervisor between controller and driver (design.md, One session, one tick).

Checks every tick, in this order: non-finite input (sample), the rig applying 0 N on its own (status
bits ``Status.TRIPPED``: watchdog, emergency stop, rig fault), stale sample (``seq`` unchanged for
``[safety] stale_ticks`` ticks), travel limits on x1, x2 and x1 − x2 (the backlash stud), non-finite
controller output, the velocity estimates the controller hands over (``Output.v1``, ``Output.v2``:
q̂2 and q̂4 of the observer (44); NaN = none, no check), timing (``[loop] max_missed`` ticks
behind). Any trip latches a fault and the force becomes 0 N in the same tick; the loop records the
reason as an event and ends the run with a non-zero exit code. A force above ``force_limit`` is
clamped, which is not a fault (``clamped`` counts the ticks).
"""

from __future__ import annotations

import math

import numpy as np

from ecp210.drivers.base import Status
from ecp210.jit import kernel
from ecp210.rig.settings import SafetySettings
from ecp210.sample import Sample

FAULT_REASONS = ("nan-input", "rig-tripped", "stale", "travel-x1", "travel-x2", "travel-dx",
                 "velocity", "nan-output", "overrun", "driver", "exception", "log")
"""Every fault reason; the tick record's ``fault`` field is ``1 + index`` (0 = no fault)."""

FAULT_CODE = {r: i + 1 for i, r in enumerate(FAULT_REASONS)}

TRIPPED = int(Status.TRIPPED)


def fault_reason(code: float) -> str:
    """The reason behind a tick record's ``fault`` value ('' for 0)."""
    i = int(code)
    return FAULT_REASONS[i - 1] if 1 <= i <= len(FAULT_REASONS) else ("" if i == 0 else "?")


class SafetySupervisor:
    """Latching limits on what the rig is told to do; ``filter`` returns the force to write."""

    def __init__(self, settings: SafetySettings, max_missed: int = 20) -> None:
        self._settings = settings
        self.max_missed = max_missed
        self.limits = limits(settings)
        """``[safety]`` as the kernel :func:`check` takes it."""
        check(self.limits, 0.0, 0.0, 0.0, False, False, 0.0, 0.0, 0.0, 0.0, False)  # load it
        self.reset()

    @property
    def settings(self) -> SafetySettings:
        """``[safety]`` of the run; setting it (a live change at a tick boundary) writes the
        new limits into :attr:`limits` in place."""
        return self._settings

    @settings.setter
    def settings(self, settings: SafetySettings) -> None:
        self._settings = settings
        self.limits[:] = limits(settings)

    def reset(self) -> None:
        """Clear the latch and the counters (a new run)."""
        self.code = 0
        """0, or ``FAULT_CODE`` of the latched fault."""
        self.reason = ""
        self.detail = ""
        self.clamped = 0
        self._seq: int | None = None
        self._same = 0

    @property
    def faulted(self) -> bool:
        """A fault is latched."""
        return self.code != 0

    def trip(self, reason: str, detail: str) -> float:
        """Latch ``reason`` (the first one wins) and return 0 N."""
        if not self.code:
            self.code = FAULT_CODE[reason]
            self.reason, self.detail = reason, detail
        return 0.0

    def filter(self, sample: Sample, u: float, signals: tuple[float, ...] = (),
               v1: float = math.nan, v2: float = math.nan, behind: int = 0) -> float:
        """The force to write for this tick: ``u`` clamped, or 0 N once a fault is latched."""
        if self.code:
            return 0.0
        s = self.settings
        seq, t, x1, x2, status = sample
        stale = False
        if seq == self._seq:
            self._same += 1
            stale = self._same >= s.stale_ticks
        else:
            self._seq, self._same = seq, 0
        code, out = check(self.limits, x1, x2, t, bool(status & TRIPPED), stale, u,
                          float(sum(signals)), v1, v2,
                          behind >= self.max_missed)
        if code:
            return self.trip(FAULT_REASONS[code - 1], self._detail(code, sample, u, signals,
                                                                   v1, v2, behind))
        if out != u:
            self.clamped += 1
        return out

    def _detail(self, code: int, sample: Sample, u: float, signals: tuple[float, ...],
                v1: float, v2: float, behind: int) -> str:
        """What tripped, in one line."""
        s = self.settings
        seq, t, x1, x2, status = sample
        return {
            "nan-input": f"sample seq {seq}: x1 = {x1}, x2 = {x2}, t = {t}",
            "rig-tripped": f"sample seq {seq}: the rig reports {status_words(status)}",
            "stale": f"sample seq {seq} unchanged for {self._same} ticks (limit "
                     f"{s.stale_ticks})",
            "travel-x1": f"x1 = {x1:.6f} m outside [{s.x1_min:g}, {s.x1_max:g}] m",
            "travel-x2": f"x2 = {x2:.6f} m outside [{s.x2_min:g}, {s.x2_max:g}] m",
            "travel-dx": f"|x1 - x2| = {abs(x1 - x2):.6f} m > {s.dx_limit:g} m (backlash stud)",
            "nan-output": f"u = {u}, non-finite signal indices "
                          f"{[i for i, v in enumerate(signals) if not math.isfinite(v)]}",
            "velocity": f"estimated velocities v1 = {v1:.4f}, v2 = {v2:.4f} m/s, limit "
                        f"{s.v_limit:g} m/s",
            "overrun": f"{behind} ticks behind schedule (limit {self.max_missed})",
        }[FAULT_REASONS[code - 1]]


def status_words(status: int) -> str:
    """The set status bits of a sample by name, the tripping ones first with what they mean
    (``WATCHDOG (no command within its watchdog period), ENABLED``)."""
    meaning = {Status.WATCHDOG: "no command within its watchdog period"}
    bits = sorted((b for b in Status if b & status), key=lambda b: not b & TRIPPED)
    return ", ".join(f"{b.name} ({meaning[b]})" if b in meaning else str(b.name)
                     for b in bits) or "no status bits"


X1_MIN, X1_MAX, X2_MIN, X2_MAX, DX_LIMIT, V_LIMIT, FORCE_LIMIT = range(7)
"""The limits vector of :func:`check` (``[safety]``)."""


def limits(s: SafetySettings) -> np.ndarray:
    """The limits vector of ``[safety]``."""
    return np.array([s.x1_min, s.x1_max, s.x2_min, s.x2_max, s.dx_limit, s.v_limit,
                     s.force_limit])


@kernel
def check(lim: np.ndarray, x1: float, x2: float, t: float, tripped: bool, stale: bool,
          u: float, signal_sum: float, v1: float, v2: float, overrun: bool) -> tuple[int, float]:
    """``(code, force)``: the first fault of a tick in the order of the module docstring
    (``FAULT_CODE``; 0 none) and the force to write, ``u`` clamped to ``±force_limit``."""
    if not (math.isfinite(x1) and math.isfinite(x2) and math.isfinite(t)):
        return 1, 0.0
    if tripped:
        return 2, 0.0
    if stale:
        return 3, 0.0
    if not lim[X1_MIN] <= x1 <= lim[X1_MAX]:
        return 4, 0.0
    if not lim[X2_MIN] <= x2 <= lim[X2_MAX]:
        return 5, 0.0
    if abs(x1 - x2) > lim[DX_LIMIT]:
        return 6, 0.0
    if not (math.isfinite(u) and math.isfinite(signal_sum)):
        return 8, 0.0
    if abs(v1) > lim[V_LIMIT] or abs(v2) > lim[V_LIMIT]:  # False for NaN: not estimated
        return 7, 0.0
    if overrun:
        return 9, 0.0
    f = lim[FORCE_LIMIT]
    return 0, (f if u > f else (-f if u < -f else u))
