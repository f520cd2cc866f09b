"""The interface box's behaviour (``docs/protocol.md``, "Rig behaviour") around the SIL plant.

One model of the firmware serves the in-process ``sim://`` backend and the wire emulator, so the
watchdog, enable latch, force clipping and status flags behave the same everywhere. It works in
rig units (encoder and DAC counts) on a rig clock given by the caller (virtual or wall time).
"""

from __future__ import annotations

import math

from ecp210.drivers.base import RigInfo, Status
from ecp210.sim.plant import Plant
from ecp210.sim.sensors import Actuator, Delay, Encoder
from ecp210.sim.settings import PlantSettings

DAC_FULL_SCALE = 32767
"""Largest magnitude of a force command in DAC counts (int16)."""
WATCHDOG_MAX = 60.0
"""Longest watchdog period a HELLO gets (s); a longer request is capped (INFO says so)."""

_ENABLED, _WATCHDOG, _LIMIT, _SATURATED = (int(Status.ENABLED), int(Status.WATCHDOG),
                                           int(Status.LIMIT), int(Status.SATURATED))
_ESTOP, _FAULT = int(Status.ESTOP), int(Status.FAULT)
"""The status bits as plain ints: IntFlag operators cost ~1 µs a tick on the hot path."""


class Firmware:
    """Rig-side state machine: disabled -> enabled by a CMD with ``enable = 1``; no valid CMD for
    the watchdog period -> 0 N and :attr:`Status.WATCHDOG`, and a fault of the rig's own
    (:meth:`rig_fault`) -> 0 N and :attr:`Status.FAULT`, each latched until a CMD with
    ``enable = 0``."""

    def __init__(self, plant: PlantSettings, *, watchdog: float = 0.010,
                 protocol: int = 0, name: str = "ecp210-sil", travel: float = 0.06,
                 quantum: float = 1e-4, calibrated: bool = True,
                 trace: list[tuple[float, int]] | None = None) -> None:
        self.settings = plant
        self.quantum = quantum
        """The plant advances in steps of this length (s): the rig's internal sample period."""
        self.plant = Plant(plant)
        """The mechanics behind the box."""
        self.plant.prepare(quantum)  # its one-time work now, not at the first command
        self.encoder = Encoder(plant.encoder)
        self.actuator = Actuator(plant.actuator)
        self.delay = Delay(plant.delay, quantum)
        """``[plant] delay`` in steps of ``quantum``: the force a step feels is the one held
        that many steps before (0 N before)."""
        act = plant.actuator
        self.newtons_per_count = act.newtons_per_count or act.force_limit / DAC_FULL_SCALE
        self._force_limit = act.force_limit
        self.default_watchdog = watchdog
        self.watchdog = watchdog
        self.protocol = protocol
        self.name = name
        self.travel = travel
        self.calibrated = calibrated
        """False: INFO reports scales of 0, as a box that was never calibrated."""
        self.trace = trace
        """When a list, every obeyed command is appended as ``(rig time, counts)``."""
        self.enabled = False
        self.latched = 0
        self.saturated = False
        self.force = 0.0
        self.last_cmd = 0.0
        self.cmd_seq = 0
        self.trips = 0
        self.rig_faults = 0
        self.fault_time = math.nan
        """Rig time of the last :meth:`rig_fault` (s)."""

    def info(self) -> RigInfo:
        """What INFO reports."""
        c = 1.0 if self.calibrated else 0.0
        return RigInfo(self.protocol, c * self.encoder.counts_per_m1,
                       c * self.encoder.counts_per_m2, c * self.newtons_per_count,
                       self.settings.actuator.force_limit, self.watchdog, self.name)

    def hello(self, t: float, watchdog: float) -> RigInfo:
        """A handshake: disable, adopt the requested watchdog period (0 = the rig's default,
        at most :data:`WATCHDOG_MAX`)."""
        self.advance(t)
        self.watchdog = min(watchdog, WATCHDOG_MAX) if watchdog > 0.0 else self.default_watchdog
        self.cmd_seq = 0
        self.last_cmd = t
        self._disable()
        return self.info()

    def _disable(self) -> None:
        self.enabled = False
        self.latched = 0
        self.force = 0.0
        self.saturated = False

    def advance(self, t: float) -> None:
        """Run the plant up to rig time ``t`` in steps of ``quantum`` with the held force
        (as :attr:`delay` lets it through; :meth:`ecp210.sim.plant.Plant.hold`), tripping the
        watchdog at the first step past its deadline."""
        plant, delay = self.plant, self.delay
        while True:
            armed = self.enabled and not self.latched
            steps, stopped = plant.hold(self.force, self.quantum, t, delay.ring, delay.n,
                                        self.last_cmd + self.watchdog if armed else math.inf)
            delay.n += steps
            if not stopped:
                break
            self._trip()
        if self.enabled and not self.latched and t > self.last_cmd + self.watchdog:
            self._trip()

    def _trip(self) -> None:
        self.latched = _WATCHDOG
        self.force = 0.0
        self.trips += 1

    def rig_fault(self, t: float, code: int) -> None:
        """A fault the rig detects itself at rig time ``t`` (``docs/protocol.md``, Faults; code
        2 = emergency stop, pressed and released): 0 N at once, FAULT (and ESTOP) latched until
        re-armed. The caller sends the FAULT frame."""
        self.advance(t)
        self.latched = _FAULT | (_ESTOP if code == 2 else 0)
        self.force = 0.0
        self.rig_faults += 1
        self.fault_time = t

    def command(self, t: float, seq: int, counts: int, enable: bool) -> None:
        """A valid CMD arrived at rig time ``t``."""
        self.advance(t)
        self.last_cmd = t
        self.cmd_seq = seq
        if not enable:
            self._disable()
            return
        if self.latched:
            return
        self.enabled = True
        u = counts * self.newtons_per_count
        self.force = self.actuator.force(u)
        self.saturated = abs(u) > self._force_limit
        if self.trace is not None:
            self.trace.append((t, counts))

    def sample(self, t: float) -> tuple[int, int, int]:
        """Encoder counts and status flags at rig time ``t``."""
        self.advance(t)
        st = self.plant.state
        x1, x2 = st.x1, st.x2
        enc1, enc2 = self.encoder.counts(x1, x2)
        status = self.latched
        if self.enabled and not status:
            status |= _ENABLED
        if self.saturated:
            status |= _SATURATED
        if self.at_limit(x1, x2):
            status |= _LIMIT
        return enc1, enc2, status

    def at_limit(self, x1: float, x2: float) -> bool:
        """The travel limit switch of either cart is active (or a position is not finite)."""
        travel = self.travel
        return abs(x1) > travel or abs(x2) > travel or not math.isfinite(x1 + x2)
