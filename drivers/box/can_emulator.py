"""CAN side of the rig emulator: the DBC protocol over a python-can bus, or as an slcan adapter
on a pseudo-terminal (the host opens ``can://slcan/<pty>``, python-can's slcan interface).
Protocols 1 and 2 (after a STREAM, TICK + TICK_STATUS on the box's timer), a HEARTBEAT at the
DBC's cycle time, every id on the configured base id.

Corruption: on the slcan serial link bytes change (the check bytes catch it); on a CAN bus a
corrupted frame is dropped, as the controllers' CRC would.
"""

from __future__ import annotations

import contextlib
import os
import select
import tty
from typing import Any

import can

from ecp210.drivers.base import RigInfo
from ecp210.drivers.box.emulator import EmulatorBase, FaultInjector
from ecp210.drivers.canmsg import CanCodec, database, default_base_id
from ecp210.drivers.protocol import (
    PROTOCOL_STREAM,
    PROTOCOL_VERSION,
    PROTOCOL_ZERO,
    STREAM_PERIOD_US,
)
from ecp210.errors import ConfigError, ProtocolError
from ecp210.sim.settings import PlantSettings

Frame = tuple[int, bytes]


class BusWire:
    """A python-can bus (``virtual`` works within one process only)."""

    def __init__(self, interface: str, channel: str, bitrate: int | None,
                 inject: FaultInjector, query: str = "") -> None:
        kwargs = {"bitrate": bitrate} if bitrate else {}
        self.bus = can.Bus(interface=interface, channel=channel, **kwargs)
        self.url = f"can://{interface}/{channel}{'?' + query if query else ''}"
        self.inject = inject

    def recv(self, timeout: float) -> list[Frame]:
        msg = self.bus.recv(timeout)
        if msg is None or msg.is_error_frame or msg.is_extended_id:
            return []
        data = bytes(msg.data)
        if self.inject.corrupt(data) != data:
            return []  # the CAN CRC would reject it
        return [(msg.arbitration_id, data)]

    def send(self, frame: Frame) -> None:
        fid, data = frame
        if self.inject.corrupt(data) != data:
            return
        with contextlib.suppress(can.CanError):
            self.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))

    def close(self) -> None:
        self.bus.shutdown()


class SlcanWire:
    """The adapter end of an slcan (Lawicel) serial link on a pty master."""

    def __init__(self, inject: FaultInjector, query: str = "") -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)
        self.url = f"can://slcan/{self.port}?sleep_after_open=0{'&' + query if query else ''}"
        self.inject = inject
        self.bad_lines = 0
        self._buf = bytearray()

    def recv(self, timeout: float) -> list[Frame]:
        try:
            ready, _, _ = select.select((self._master,), (), (), timeout)
            data = os.read(self._master, 4096) if ready else b""
        except OSError:  # EIO / EAGAIN: nobody connected, nothing there
            return []
        self._buf += self.inject.corrupt(data)
        *lines, rest = self._buf.split(b"\r")
        self._buf = bytearray(rest[-64:])
        out = []
        for line in lines:
            if line[:1] == b"t":
                try:
                    fid, dlc = int(line[1:4], 16), int(line[4:5], 16)
                    payload = bytes.fromhex(line[5:5 + 2 * dlc].decode("ascii"))
                    if len(payload) != dlc or len(line) != 5 + 2 * dlc:
                        raise ValueError(line)
                except ValueError:
                    self.bad_lines += 1
                    continue
                out.append((fid, payload))
            elif line:
                self._write(b"\r")  # O, C, S6, V...: acknowledge, as an adapter does
        return out

    def _write(self, data: bytes) -> None:
        with contextlib.suppress(OSError):  # host not reading / not connected: lost
            os.write(self._master, self.inject.corrupt(data))

    def send(self, frame: Frame) -> None:
        fid, data = frame
        self._write(f"t{fid:03X}{len(data)}{data.hex().upper()}\r".encode())

    def close(self) -> None:
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._master = self._slave = -1


class CanEmulator(EmulatorBase):
    """The CAN protocol around the SIL plant; the host connects to :attr:`url` (which carries
    ``base_id`` when it is not the default)."""

    versions = (PROTOCOL_VERSION, PROTOCOL_STREAM, PROTOCOL_ZERO)

    def __init__(self, plant: PlantSettings, *, interface: str = "slcan",
                 channel: str | None = None, bitrate: int | None = None,
                 base_id: int | None = None, **kwargs: Any) -> None:
        super().__init__(plant, **kwargs)
        self.codec = CanCodec(base_id)
        query = "" if base_id is None or base_id == default_base_id() else \
            f"base_id=0x{base_id:03x}"
        if interface == "slcan":
            if channel:
                raise ConfigError("emulate can --interface slcan: the channel is the "
                                  "pseudo-terminal it creates; do not give --channel")
            self.wire: BusWire | SlcanWire = SlcanWire(self.inject, query)
        else:
            self.wire = BusWire(interface, channel or "ecp210", bitrate, self.inject, query)
        self._heartbeat_us = database().get_message_by_name("HEARTBEAT").cycle_time * 1000
        """HEARTBEAT period (µs): the DBC's ``GenMsgCycleTime``."""
        self.heartbeats = 0
        self._next_heartbeat_us = 0

    @property
    def url(self) -> str:
        """What to pass to ``ecp210 run --driver``."""
        return self.wire.url

    def receive(self, timeout: float) -> None:
        frames = self.wire.recv(timeout)
        if isinstance(self.wire, SlcanWire):
            self.stats.protocol_errors += self.wire.bad_lines
            self.wire.bad_lines = 0
        now = self.now()
        for fid, data in frames:
            self.handle(fid, data, now)

    def handle(self, fid: int, data: bytes, now: float) -> None:
        """One received frame at rig time ``now``: decode, obey, answer (nothing while the box
        hangs), after every TICK due by then (a frame the emulator reads late, after a stall
        of its process, does not cancel the TICKs the box owed before it came)."""
        self.run_stream(now)
        self.advance(now)
        if self.firmware.hung:
            return
        try:
            decoded = self.codec.decode(fid, data)
        except ProtocolError:
            self.stats.protocol_errors += 1
            return
        if decoded is None:
            return  # someone else's message
        if (decoded[0] == "STREAM" and PROTOCOL_STREAM not in self.versions) or (
                decoded[0] in ("ZERO", "SCALES") and PROTOCOL_ZERO not in self.versions):
            return  # an older box knows no such message: someone else's id
        self.stats.frames += 1
        if self.inject.drop():
            return
        name, sig = decoded
        fw = self.firmware
        if name == "POLL":
            self.stats.polls += 1
            enc1, enc2, status = fw.sample(now)
            for frame in self.codec.sample(sig["Seq"], fw.cmd_seq, round(now * 1e6), enc1,
                                           enc2, status):
                self.reply(frame)
        elif name == "CMD":
            if not self.codec.cmd_ok(data):
                self.stats.crc_errors += 1
            elif data[4] & 0xFE:  # reserved flag bits set: invalid, as on serial
                self.stats.protocol_errors += 1
            elif not self._session:
                self.stats.ignored += 1
            else:
                self.command(now, sig["Seq"], sig["Force"], bool(sig["Enable"]))
        elif name == "STREAM":
            period = sig["Period"]
            if not self._session or fw.protocol < PROTOCOL_STREAM:
                self.stats.ignored += 1
            elif period and not STREAM_PERIOD_US[0] <= period <= STREAM_PERIOD_US[1]:
                self.send_fault(255, f"stream period {period} us unsupported", period)
            else:
                self.start_stream(period, now)
        elif name == "ZERO":
            if not self.codec.zero_ok(data):
                self.stats.crc_errors += 1
            elif (answer := self.zero(now, sig["Seq"])) is not None:
                self.reply(self.codec.zeroed(*answer))
        elif name == "SCALES":
            self.scales(now, sig["CountsPerM1"], sig["CountsPerM2"])
        elif name == "HELLO":
            self._session = self.open_session(sig["Version"], now)
            if not self._session:
                self.send_fault(1, "unsupported protocol version", max(self.versions))
            self.send_info(fw.hello(now, sig["Watchdog"] / 1e6))
        else:
            self.stats.protocol_errors += 1  # a rig-to-host message sent to the rig

    def send_info(self, info: RigInfo) -> None:
        for frame in self.codec.info(info.protocol, info.counts_per_m1, info.counts_per_m2,
                                     info.newtons_per_count, info.force_limit,
                                     round(info.watchdog * 1e6), info.name):
            self.reply(frame)

    def send_tick(self, seq: int, cmd_seq: int, t_us: int, enc1: int, enc2: int,
                  status: int) -> None:
        for frame in self.codec.sample(seq, cmd_seq, t_us, enc1, enc2, status,
                                       ("TICK", "TICK_STATUS")):
            self.reply(frame)

    def periodic(self, now: float) -> None:
        """The HEARTBEAT timer: every 100 ms (the DBC's cycle time) from power-up, stamped with
        the timer's instant (a late pass sends once and stays on the grid); without the
        configured latency or drops."""
        self.advance(now)
        now_us = round(now * 1e6)
        due = self._next_heartbeat_us
        if now_us < due or self.firmware.hung:
            return
        period = self._heartbeat_us
        self._next_heartbeat_us = due + period * ((now_us - due) // period + 1)
        fw = self.firmware
        version = fw.protocol if self._session else 0
        # straight onto the wire: not subject to the injected drops, so the fault generator's
        # sequence does not depend on how long the box has been running
        self.wire.send(self.codec.heartbeat(version, fw.sample(now)[2], bool(self.stream_us),
                                            fw.cmd_seq, due, self.heartbeats))
        self.heartbeats += 1

    def send_fault(self, code: int, detail: str, info: int = 0) -> None:
        self.reply(self.codec.encode("FAULT", {"Code": code, "Info": info}))

    def transmit(self, item: Any, t: float) -> None:
        if not self.inject.drop():
            self.wire.send(item)

    def close(self) -> None:
        with contextlib.suppress(OSError, can.CanError):
            self.wire.close()
