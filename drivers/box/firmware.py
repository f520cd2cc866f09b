"""The interface box's behaviour (``docs/protocol.md``, "Rig behaviour") around the SIL plant.

One model of the firmware serves the in-process ``sim://`` backend and the wire emulator, so the
watchdog, enable latch, force clipping and status flags behave the same everywhere. It works in
rig units (encoder and DAC counts) on a rig clock given by the caller (virtual or wall time).
"""

from __future__ import annotations

import math

from ecp210.drivers.base import RigInfo, Status
from ecp210.drivers.protocol import COUNTS_MAX, WATCHDOG_MIN_US, clip_counts, scales_ok
from ecp210.sim.plant import Plant
from ecp210.sim.sensors import Actuator, Delay, Encoder
from ecp210.sim.settings import PlantSettings

WATCHDOG_MAX = 60.0
"""Longest watchdog period a HELLO gets (s); a longer request is capped (INFO says so)."""

_ENABLED, _WATCHDOG, _LIMIT, _SATURATED = (int(Status.ENABLED), int(Status.WATCHDOG),
                                           int(Status.LIMIT), int(Status.SATURATED))
_ESTOP, _FAULT = int(Status.ESTOP), int(Status.FAULT)
"""The status bits as plain ints: IntFlag operators cost ~1 µs a tick on the hot path."""


FAULT_ESTOP, FAULT_LIMIT, FAULT_OTHER = 2, 4, 255
"""The FAULT codes of the rig's own inputs and of its watchdog reset (``docs/protocol.md``,
Faults)."""
HW_WATCHDOG = 0.005
"""Period of the box's hardware watchdog (s): the C firmware's ``HAL_WATCHDOG_US``."""


def wrap32(counts: int) -> int:
    """``counts`` as the box's signed 32-bit count (two's complement: it wraps at ±2³¹)."""
    return (counts + 0x8000_0000) % 0x1_0000_0000 - 0x8000_0000


class Firmware:
    """Rig-side state machine: disabled -> enabled by a CMD with ``enable = 1``; no valid CMD for
    the watchdog period -> 0 N and :attr:`Status.WATCHDOG`, and a fault of the rig's own (the
    E-stop, :meth:`rig_fault`; a limit switch becoming active, :meth:`at_limit`) -> 0 N and
    :attr:`Status.FAULT`, each latched until a CMD with ``enable = 0`` (a fault only once its
    cause is gone)."""

    def __init__(self, plant: PlantSettings, *, watchdog: float = 0.010,
                 protocol: int = 0, name: str = "ecp210-sil", travel: float = 0.065,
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
        self.newtons_per_count = act.newtons_per_count or act.force_limit / COUNTS_MAX
        self.max_counts = clip_counts(act.force_limit, self.newtons_per_count)
        """The clip in DAC counts (``docs/protocol.md`` section 2, rule 3)."""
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
        self.hung_at = math.nan
        """Rig time the box's main loop stopped (:meth:`hang`); NaN while it runs."""
        self.resets = 0
        """Resets by the hardware watchdog."""
        self.limit_active = False
        """The limit input at the last internal sample (its edge latches FAULT | LIMIT)."""
        self.scales: tuple[float, float] | None = None
        """The encoder scales a SCALES stored (:meth:`store_scales`), which INFO reports until
        power-up; None: the box's own."""
        self.zero = (0, 0)
        """The counts of each encoder taken as its zero (:meth:`zero_encoders`; 0 from
        power-up, the counts at the instant of a hardware watchdog's reset)."""
        self.raised: list[int] = []
        """FAULT codes the box latched on its own inputs in :meth:`advance` (the limit), for
        the wire to send as FAULT frames and clear."""

    def info(self) -> RigInfo:
        """What INFO reports."""
        c = 1.0 if self.calibrated else 0.0
        cpm1, cpm2 = self.scales or (c * self.encoder.counts_per_m1,
                                     c * self.encoder.counts_per_m2)
        return RigInfo(self.protocol, cpm1, cpm2, c * self.newtons_per_count,
                       self.settings.actuator.force_limit, self.watchdog, self.name)

    def store_scales(self, counts_per_m1: float, counts_per_m2: float) -> bool:
        """A SCALES (``docs/protocol.md`` section 8): whether the box took both (each 0 or
        within :data:`~ecp210.drivers.protocol.SCALES_RANGE`) as the scales INFO reports.
        They only describe the encoders: the plant's are unchanged."""
        if not scales_ok(counts_per_m1, counts_per_m2):
            return False
        self.scales = (counts_per_m1, counts_per_m2)
        return True

    def hello(self, t: float, watchdog: float) -> RigInfo:
        """A handshake: disable, adopt the requested watchdog period (0 = the rig's default;
        at least 1 ms, at most :data:`WATCHDOG_MAX`)."""
        self.advance(t)
        self.watchdog = (min(max(watchdog, WATCHDOG_MIN_US * 1e-6), WATCHDOG_MAX)
                         if watchdog > 0.0 else self.default_watchdog)
        self.cmd_seq = 0
        self.last_cmd = t
        self._disable()
        return self.info()

    def _disable(self) -> None:
        self.enabled = False
        self.latched = 0
        self.force = 0.0
        self.saturated = False
        if self.limit_active:  # re-armed only once the cause is gone
            self._latch_fault(_LIMIT)

    def _latch_fault(self, cause: int) -> None:
        """0 N and FAULT | ``cause`` latched (it replaces a WATCHDOG latch)."""
        self.latched = (self.latched & ~_WATCHDOG) | _FAULT | cause
        self.force = 0.0

    def _limit(self) -> None:
        """The limit input, sampled: active now and not before -> FAULT | LIMIT latched and
        FAULT(4) raised."""
        st = self.plant.state
        active = self.at_limit(st.x1, st.x2)
        if active and not self.limit_active:
            self._latch_fault(_LIMIT)
            self.raised.append(FAULT_LIMIT)
        self.limit_active = active

    def advance(self, t: float) -> None:
        """Run the plant up to rig time ``t`` in steps of ``quantum`` with the held force
        (as :attr:`delay` lets it through), sampling the limit input and then tripping the
        watchdog at the first step past its deadline."""
        plant, q, delay = self.plant, self.quantum, self.delay
        st = plant.state
        end = t + 1e-6 * q
        while st.t + q <= end:
            if self.hung_at == self.hung_at:  # not NaN: only the hardware watchdog runs
                self._hardware(st.t)
            else:
                self._limit()
                if self.enabled and not self.latched and st.t > self.last_cmd + self.watchdog:
                    self._trip()
            plant.step(delay(self.force), q)
        if self.hung_at == self.hung_at:
            self._hardware(t)
            return
        self._limit()
        if self.enabled and not self.latched and t > self.last_cmd + self.watchdog:
            self._trip()

    @property
    def hung(self) -> bool:
        """The main loop is stopped (:meth:`hang`): nothing is answered or sent."""
        return not math.isnan(self.hung_at)

    def hang(self, t: float) -> None:
        """The box's main loop stops at rig time ``t`` (a firmware hang): the held force stays
        on, nothing is sampled or answered, until the hardware watchdog resets the box."""
        self.advance(t)
        self.hung_at = t

    def _hardware(self, t: float) -> None:
        """The hardware watchdog at rig time ``t`` of a hung box: past :data:`HW_WATCHDOG` it
        resets the box to its power-up state (0 N, disabled, the default watchdog, no
        session: the wire's part) and raises FAULT(255) for the wire to send."""
        if t > self.hung_at + HW_WATCHDOG:
            self.hung_at = math.nan
            self.resets += 1
            self.watchdog = self.default_watchdog
            self.cmd_seq = 0
            self.last_cmd = t
            self.limit_active = False  # sampled again from power-up: still active -> trips
            st = self.plant.state  # positions count from the reset, as from a power-up
            self.zero = self.encoder.counts(st.x1, st.x2)
            self.scales = None
            self._disable()
            self.raised.append(FAULT_OTHER)

    def _trip(self) -> None:
        self.latched = _WATCHDOG
        self.force = 0.0
        self.trips += 1

    def rig_fault(self, t: float, code: int) -> None:
        """A fault the rig detects itself at rig time ``t`` (``docs/protocol.md``, Faults; code
        2 = emergency stop, pressed and released): 0 N at once, FAULT (and ESTOP) latched until
        re-armed. The caller sends the FAULT frame."""
        self.advance(t)
        self._latch_fault(_ESTOP if code == FAULT_ESTOP else 0)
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
        top = self.max_counts
        self.saturated = abs(counts) > top
        self.force = self.actuator.force(max(-top, min(top, counts)) * self.newtons_per_count)
        if self.trace is not None:
            self.trace.append((t, counts))

    def positions(self) -> tuple[int, int]:
        """Both encoders now (counts from their zero, the box's 32-bit counts: they wrap)."""
        st = self.plant.state
        enc1, enc2 = self.encoder.counts(st.x1, st.x2)
        z1, z2 = self.zero
        return wrap32(enc1 - z1), wrap32(enc2 - z2)

    def zero_encoders(self, t: float) -> tuple[bool, int, int]:
        """A ZERO at rig time ``t`` (``docs/protocol.md`` section 8): unless the amplifier is
        enabled, both encoders' counts now become their zero, together. Returns whether it
        was done and the positions just before."""
        self.advance(t)
        enc1, enc2 = self.positions()
        if self.enabled and not self.latched:
            return False, enc1, enc2
        z1, z2 = self.zero
        self.zero = (z1 + enc1, z2 + enc2)
        return True, enc1, enc2

    def sample(self, t: float) -> tuple[int, int, int]:
        """Encoder counts and status flags at rig time ``t``."""
        self.advance(t)
        enc1, enc2 = self.positions()
        status = self.latched
        if self.enabled and not status:
            status |= _ENABLED
        if self.saturated:
            status |= _SATURATED
        if self.limit_active:
            status |= _LIMIT
        return enc1, enc2, status

    def at_limit(self, x1: float, x2: float) -> bool:
        """The travel limit switch of either cart is active (or a position is not finite): the
        box's limit input, sampled at every internal step."""
        travel = self.travel
        return abs(x1) > travel or abs(x2) > travel or not math.isfinite(x1 + x2)
