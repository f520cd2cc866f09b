"""The C firmware (``firmware/``, host port) in front of the SIL plant: ``ecp210 emulate serial
--firmware c`` and ``ecp210 emulate can --firmware c``.

:class:`CFirmware` is the Python box model (:class:`~ecp210.drivers.box.firmware.Firmware`) with its
protocol logic replaced by the C core: it keeps the model's plant, encoders and actuator, hands
the C box the plant's encoder counts through the HAL (as 16-bit counters, so the core's wrap
handling runs on every negative position) and applies the DAC counts the box writes.
:class:`CSerialEmulator` passes the line's bytes to the C core unparsed; the core's own stream
timer (protocol v2) sends its TICKs from the service passes the emulator runs, into a transmit
queue the line sizes (the core drops, counts and reports a frame that does not fit).
:class:`CCanEmulator` hands it each CAN frame (the C core's CAN link speaks versions 1 and 2 and
sends the HEARTBEAT from its own timer).
"""

from __future__ import annotations

import math
from typing import Any

from ecp210.drivers.box.can_emulator import CanEmulator
from ecp210.drivers.box.cbox import WIRE_CAN, WIRE_SERIAL, CBox
from ecp210.drivers.box.emulator import EmulatorBase, SerialEmulator
from ecp210.drivers.box.firmware import Firmware
from ecp210.drivers.protocol import PROTOCOL_STREAM, PROTOCOL_VERSION, PROTOCOL_ZERO
from ecp210.errors import ConfigError
from ecp210.sim.settings import PlantSettings

ESTOP = 2
"""The only fault the host port's HAL can raise (its E-stop input)."""


class CFirmware(Firmware):
    """The plant behind the C core; the core's state machine replaces the model's."""

    wires = WIRE_SERIAL
    """Where the C box serves (and reports its own faults)."""

    def __init__(self, plant: PlantSettings, **kwargs: Any) -> None:
        super().__init__(plant, **kwargs)
        c = 1.0 if self.calibrated else 0.0
        limit = plant.actuator.force_limit
        self.box = CBox(counts_per_m1=c * self.encoder.counts_per_m1,
                        counts_per_m2=c * self.encoder.counts_per_m2,
                        newtons_per_count=c * self.newtons_per_count, force_limit=limit,
                        max_counts=self.max_counts,
                        watchdog_us=round(self.watchdog * 1e6), name=self.name,
                        wires=self.wires)
        self.now_us = 0
        """The box's clock (µs since the emulator started, not wrapped)."""

    def _inputs(self, t: float, estop: bool = False) -> None:
        """The plant's state on the HAL, at rig time ``t`` or the latest time given so far
        (a plant step can start up to a quantum before the last frame's time; the box's
        clock, like a real one, never runs backwards)."""
        st = self.plant.state
        enc1, enc2 = self.encoder.counts(st.x1, st.x2)
        self.now_us = max(self.now_us, round(t * 1e6))
        self.box.inputs(self.now_us, enc1, enc2, estop=estop,
                        limit=self.at_limit(st.x1, st.x2))

    def advance(self, t: float) -> None:
        """Run the plant up to rig time ``t`` in steps of ``quantum``, the C box serviced at
        every step (its watchdog, at the model's 10 kHz) and its DAC output applied (through the
        model's :attr:`delay`)."""
        plant, q, box = self.plant, self.quantum, self.box
        st = plant.state
        end = t + 1e-6 * q
        while st.t + q <= end:
            self._pass(st.t)
            plant.step(self.delay(self.actuator.force(box.dac * self.newtons_per_count)), q)
        self._pass(t)
        self.trips = box.state().trips

    def _pass(self, t: float) -> None:
        """The C box at rig time ``t``: a pass of its main loop, or while it hangs only its
        hardware (the watchdog that resets it and so ends the hang)."""
        self._inputs(t)
        if not self.hung:
            self.box.service()
        elif self.box.hardware():
            self.hung_at = math.nan
            self.resets += 1

    def rig_fault(self, t: float, code: int) -> None:
        """Press and release the E-stop at rig time ``t``: the C box latches and queues its
        FAULT frame (:meth:`sent`)."""
        if code != ESTOP:
            raise ConfigError(f"C firmware: rig fault code {code}; the host port's HAL can "
                              f"raise {ESTOP} (estop) only")
        self.advance(t)
        self._inputs(t, estop=True)
        self.box.service()
        self._inputs(t)
        self.box.service()
        self.rig_faults += 1
        self.fault_time = t

    def serial(self, t: float, data: bytes) -> bytes:
        """Bytes that arrived at rig time ``t``; returns what the box sent in answer (nothing
        while it hangs: the bytes are lost)."""
        self.advance(t)
        if not self.hung:
            self.box.serial(data)
        return self.box.sent()

    def sent(self) -> bytes:
        """Bytes the box sent outside an answer (its FAULT frames)."""
        return self.box.sent()


class CCanFirmware(CFirmware):
    """The C core serving the CAN wire."""

    wires = WIRE_CAN


def mirror(em: EmulatorBase, fw: CFirmware, now: float) -> None:
    """After a call into the C box at rig time ``now``: its counters and stream timer mirrored
    on the emulator ``em`` (which runs the timer's service passes)."""
    state = fw.box.state()
    if state.session and em.session_start is None:
        em.session_start = now
    if state.commands and em.first_command is None:
        em.first_command = now
    st = em.stats
    st.commands, st.ignored, st.polls = state.commands, state.ignored, state.samples
    st.frames, st.crc_errors, st.protocol_errors = (state.frames, state.crc_errors,
                                                    state.bad_frames)
    st.ticks, st.tx_dropped = state.ticks, state.tx_dropped
    em.stream_us = state.stream_us
    ahead = (state.next_us - fw.now_us) & 0xFFFFFFFF  # the box's 32-bit clock, unwrapped
    em._next_us = fw.now_us + (ahead - (1 << 32) if ahead >= 1 << 31 else ahead)


class CSerialEmulator(SerialEmulator):
    """The serial emulator with the C core speaking the protocol. Its counters are the C
    box's; of the injected faults, ``drop`` loses whole answers (incoming bytes reach the box
    unparsed, so no single incoming frame can be dropped), the others act as in Python."""

    firmware: CFirmware
    versions = (PROTOCOL_VERSION, PROTOCOL_STREAM, PROTOCOL_ZERO)
    """The versions the C core serves on the serial wire."""

    def __init__(self, plant: PlantSettings, **kwargs: Any) -> None:
        super().__init__(plant, model=CFirmware, **kwargs)

    def _room(self, now: float) -> None:
        """Before a call into the C box at rig time ``now``: the room of its transmit queue
        (``hal_serial_write`` refuses a frame that does not fit, and the core counts and
        reports it)."""
        self.firmware.box.tx_room = max(self.tx_room(now), 0)

    def _collect(self, out: bytes, now: float) -> None:
        """After a call into the C box at rig time ``now``: its counters and stream timer
        mirrored here, what it sent queued."""
        mirror(self, self.firmware, now)
        if out:
            self.reply(out, now)

    def reply(self, item: bytes, at: float | None = None) -> None:
        """Queue the bytes the C box sent at rig time ``at``: its own transmit queue took them
        (:meth:`_room`), so they are not checked again."""
        EmulatorBase.reply(self, item, at)

    def feed(self, data: bytes, now: float) -> None:
        self.run_stream(now)
        self._room(now)
        self._collect(self.firmware.serial(now, data), now)

    def advance(self, now: float) -> None:
        """The C box serviced up to rig time ``now``: first the pass of every TICK due by
        then, each with the queue's room at its instant (a board's UART drains while its
        main loop catches up), so the emulator's own stalls cost no TICK."""
        self.run_stream(now)
        self._service(now)

    def _service(self, now: float) -> None:
        """The C box serviced up to rig time ``now``: its stream timer may have sent a TICK,
        its serial link an overflow report."""
        self._room(now)
        self.firmware.advance(now)
        self._collect(self.firmware.sent(), now)

    def stream_tick(self) -> None:
        """Service the C box at the latch instant due: its timer sends the TICK."""
        self._service(self._next_us * 1e-6)

    def send_fault(self, code: int, detail: str, info: int = 0) -> None:
        """The C box sends its own FAULT frame (its text, not ``detail``)."""
        self._collect(self.firmware.sent(), self.firmware.now_us * 1e-6)


class CCanEmulator(CanEmulator):
    """The CAN emulator with the C core speaking the protocol: each frame goes to the C box
    as it came (no injected drop of an incoming frame; replies are dropped and delayed as in
    Python). The C box's HEARTBEATs go straight onto the wire, as the Python box's do."""

    firmware: CFirmware
    versions = (PROTOCOL_VERSION, PROTOCOL_STREAM, PROTOCOL_ZERO)

    def __init__(self, plant: PlantSettings, **kwargs: Any) -> None:
        super().__init__(plant, model=CCanFirmware, **kwargs)

    def _collect(self, now: float) -> None:
        mirror(self, self.firmware, now)
        heartbeat = self.codec.ids["HEARTBEAT"]
        for frame in self.firmware.box.sent_can():
            if frame[0] == heartbeat:  # not subject to the injected latency and drops
                self.wire.send(frame)
                self.heartbeats += 1
            else:
                self.reply(frame)

    def handle(self, fid: int, data: bytes, now: float) -> None:
        """One frame at rig time ``now``, after the pass of every TICK due by then, each with
        its frames collected (a catch-up after a stall of the emulator's process sent more
        than the host port's 64 CAN frames in one call, and the box's answer was lost)."""
        self.run_stream(now)
        self.firmware.advance(now)
        if not self.firmware.hung:  # a hung box reads nothing
            self.firmware.box.can(fid, data)
        self._collect(now)

    def advance(self, now: float) -> None:
        """The C box serviced up to rig time ``now``: its stream timer may have sent a TICK."""
        self.firmware.advance(now)
        self._collect(now)

    def stream_tick(self) -> None:
        """Service the C box at the latch instant due: its timer sends the TICK pair."""
        self.advance(self._next_us * 1e-6)

    def periodic(self, now: float) -> None:
        """The C box serviced up to rig time ``now``: its timer may have sent a HEARTBEAT."""
        self.advance(now)

    def send_fault(self, code: int, detail: str, info: int = 0) -> None:
        """The C box sends its own FAULT frame."""
        self._collect(self.firmware.now_us * 1e-6)
