"""``can://INTERFACE/CHANNEL?bitrate=…&stream=0|1&base_id=0x110``: the interface box on a CAN
bus (``ecp210.dbc``, ``docs/protocol.md`` sections 4 and 7).

Any python-can interface: ``can://socketcan/can0``, ``can://virtual/rig`` (in-process),
``can://slcan//dev/ttyACM0`` (the channel is everything after the interface's slash; slcan uses
:class:`~ecp210.drivers.slcan.BufferedSlcanBus`, python-can's slcan with a faster reader).

The session (handshake, sequence numbers, stream; ``ecp210.drivers.boxsession``) is the one
``serial://`` has too; this module is its transport: the protocol's frames as the DBC's
messages (a SAMPLE or TICK is a pair with its STATUS, INFO four messages).

Polled (``stream=0``, the default, protocol 1): :meth:`read` sends POLL and waits for SAMPLE +
STATUS echoing its seq; :meth:`write` sends CMD. Streamed (``stream=1``, protocol 2): after the
handshake the box is sent STREAM at the control period and sends TICK + TICK_STATUS on its own
timer; the driver offers the hardware clock (:class:`~ecp210.drivers.boxstream.BoxStream`, the
same host side as ``serial://...?stream=1``). A pair whose check byte is wrong counts as a CRC
error.

Options besides ecp210's (``stream``, ``base_id``): python-can's own keywords (``bitrate``,
``data_bitrate``, ``fd``, ``receive_own_messages``) and the named keywords of the interface's
bus class (``tty_baudrate`` for slcan, ``local_loopback`` for socketcan, ...), typed from their
defaults; ``config=default`` (python-can's config files and ``CAN_*`` environment variables,
``can.util.load_config``) or ``config=PATH`` reads the rest, from section ``section=NAME``
(default ``default``), so ``can://?config=default`` takes interface and channel from there too;
the URL's values win. Anything else is refused with the list of what is allowed. An interface
whose vendor library is missing (``can://kvaser/0``, ``can://neovi/1``) is one line saying what
to install (:class:`~ecp210.errors.MissingSdkError`, exit 2).
"""

from __future__ import annotations

import contextlib
import time
from typing import Any, ClassVar

import can
from can.exceptions import CanInterfaceNotImplementedError

from ecp210.drivers import URL_FORMS, protocol
from ecp210.drivers.boxsession import BoxSession
from ecp210.drivers.canmsg import CanCodec
from ecp210.drivers.canurl import OWN_OPTIONS, missing_sdk, parse_can_url, quiet_python_can
from ecp210.drivers.serial import check_port
from ecp210.drivers.settings import DriverSettings
from ecp210.drivers.slcan import BufferedSlcanBus
from ecp210.errors import (
    ConfigError,
    DriverConfigError,
    DriverError,
    DriverInitializationError,
    ProtocolError,
)

INFO_PARTS = ("INFO", "INFO_ENC", "INFO_DAC", "INFO_NAME")
"""The messages of one INFO (a HELLO's answer)."""
PAIRS = {"STATUS": ("SAMPLE", protocol.SampleFrame),
         "TICK_STATUS": ("TICK", protocol.Tick)}
"""The second message of a sample pair -> its first message and the frame they make."""


class CanDriver(BoxSession):
    """The box session over a CAN bus; see the module docstring."""

    scheme = "can"
    url_form = URL_FORMS["can"]
    options: ClassVar[dict[str, str]] = {
        **OWN_OPTIONS, "bitrate": "CAN bit rate (bit/s)",
        "data_bitrate": "CAN FD data phase bit rate (bit/s)", "fd": "CAN FD (0/1)",
        "receive_own_messages": "python-can: also receive what this bus sends (0/1)"}
    checks_options = True
    clock_bits = 24

    def __init__(self, url: str, settings: DriverSettings | None = None, period: float = 1e-3,
                 interface: str = "virtual", channel: str = "rig",
                 bus_kwargs: dict[str, Any] | None = None, *, stream: bool = False,
                 base_id: int | None = None) -> None:
        super().__init__(url, settings, period, stream=stream)
        self.interface = interface
        self.channel = channel
        self.bus_kwargs = bus_kwargs or {}
        try:
            self.codec = CanCodec(base_id)
        except ConfigError as exc:
            raise DriverConfigError(f"driver URL {url!r}: {exc}") from None
        self._bus: can.BusABC | None = None
        self._half: tuple[str, dict[str, Any], bytes] | None = None
        """A SAMPLE or TICK whose STATUS has not come yet."""
        self._info: dict[str, dict[str, Any]] = {}
        """The INFO messages come so far."""

    @classmethod
    def from_url(cls, url: str, location: str, options: dict[str, str], *,
                 settings: DriverSettings, period: float) -> CanDriver:
        interface, channel, kwargs, stream, base_id = parse_can_url(url, location, options,
                                                                    period)
        return cls(url, settings, period, interface, channel, kwargs, stream=stream,
                   base_id=base_id)

    # -- the transport (BoxSession) ------------------------------------------------------------

    def _send(self, frame: protocol.Frame) -> bool:
        codec = self.codec
        match frame:
            case protocol.Cmd(seq, counts, enable):
                fid, data = codec.cmd(seq, counts, enable)
            case protocol.Poll(seq):
                fid, data = codec.encode("POLL", {"Seq": seq})
            case protocol.Stream(period_us):
                fid, data = codec.encode("STREAM", {"Period": period_us})
            case protocol.Zero(seq):
                fid, data = codec.zero(seq)
            case protocol.Scales(counts_per_m1, counts_per_m2):
                fid, data = codec.encode("SCALES", {"CountsPerM1": counts_per_m1,
                                                    "CountsPerM2": counts_per_m2})
            case protocol.Hello(version, watchdog_us):
                fid, data = codec.encode("HELLO", {"Version": version, "Watchdog": watchdog_us})
            case _:
                raise TypeError(f"not a host frame: {frame!r}")
        try:
            self._bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        except (can.CanError, OSError) as exc:
            raise DriverError(f"{self.url}: cannot send on {self.interface} channel "
                              f"{self.channel}: {exc}") from None
        return True

    def _receive(self, deadline: float) -> protocol.Frame | None:
        """The next frame the box's messages make; a pair whose check byte fails is a CRC
        error."""
        while (m := self._recv(deadline)) is not None:
            name, sig, data = m
            if name in PAIRS:
                first, kind = PAIRS[name]
                half, self._half = self._half, None
                if half is None or half[0] != first or half[1]["Seq8"] != sig["Seq"] & 0xFF \
                        or not self.codec.pair_ok(half[2], data):
                    self.note_error("crc")
                    continue
                self._rx_ns = time.monotonic_ns()
                s = half[1]
                return kind(sig["Seq"], sig["CmdSeq"], sig["RigTime"], s["Enc1"], s["Enc2"],
                            self.codec.flags(s))
            if name in ("SAMPLE", "TICK"):
                self._half = (name, sig, data)
            elif name == "ZEROED":
                return protocol.Zeroed(sig["Seq8"], sig["Result"], sig["Enc1"], sig["Enc2"])
            elif name == "FAULT":
                code, info = sig["Code"], sig["Info"]
                speaks = protocol.FAULT_CODES.get(code) == "version"
                return protocol.Fault(code, f"it speaks {info}" if speaks else
                                      f"info {info}")
            elif name in INFO_PARTS:
                self._info[name] = sig
                if len(self._info) == len(INFO_PARTS):
                    got, self._info = self._info, {}
                    enc, dac = got["INFO_ENC"], got["INFO_DAC"]
                    return protocol.Info(
                        got["INFO"]["Version"], enc["CountsPerM1"], enc["CountsPerM2"],
                        dac["NewtonsPerCount"], dac["ForceLimit"], got["INFO"]["Watchdog"],
                        self.codec.name_of(got["INFO_NAME"]))
        return None

    def _recv(self, deadline: float) -> tuple[str, dict[str, Any], bytes] | None:
        """The next message of ours, None at the deadline; malformed input is counted."""
        while True:  # at least one look, so a deadline already past takes what is queued
            try:
                msg = self._bus.recv(max(0.0, deadline - time.monotonic()))
            except (can.CanOperationError, ValueError, IndexError) as exc:
                if not isinstance(exc, ValueError | IndexError) and not isinstance(
                        exc.__cause__, ValueError):
                    raise DriverError(f"{self.url}: {self.interface} channel {self.channel} "
                                      f"failed: {exc}") from None
                self._garbled()
                continue
            if msg is None:
                return None
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                continue
            try:
                decoded = self.codec.decode(msg.arbitration_id, msg.data)
            except ProtocolError:
                self.note_error("protocol")
                continue
            if decoded is not None:
                return decoded[0], decoded[1], bytes(msg.data)

    def _garbled(self) -> None:
        """An slcan line garbled on the adapter's serial link: python-can raised on it (and
        keeps bytes that are not UTF-8 in its line buffer, wedging every later read)."""
        self.note_error("protocol")
        buf = getattr(self._bus, "_buffer", None)
        if isinstance(buf, bytearray):
            buf.clear()

    def _connect(self) -> None:
        names = ["FAULT", "SAMPLE", "STATUS", "INFO", "INFO_ENC", "INFO_DAC", "INFO_NAME"]
        if self.stream:
            names += ["TICK", "TICK_STATUS"]
        if self.settings.zero_on_open:
            names.append("ZEROED")
        filters = [{"can_id": self.codec.ids[n], "can_mask": 0x7FF, "extended": False}
                   for n in names]
        slcan = self.interface == "slcan"
        if slcan:
            check_port(self.url, self.channel)
        try:
            with quiet_python_can():
                if slcan:
                    self._bus = BufferedSlcanBus(channel=self.channel, can_filters=filters,
                                                 **self.bus_kwargs)
                else:
                    self._bus = can.Bus(interface=self.interface, channel=self.channel,
                                        can_filters=filters, **self.bus_kwargs)
        except (ImportError, NameError, CanInterfaceNotImplementedError) as exc:
            raise missing_sdk(self.url, self.interface, exc) from None
        except (can.CanError, OSError, ValueError) as exc:
            if slcan:
                check_port(self.url, self.channel, probe=True)
            if isinstance(exc, OSError) and "librar" in str(exc):
                raise missing_sdk(self.url, self.interface, exc) from None
            raise DriverInitializationError(
                f"{self.url}: cannot open {self.interface} channel {self.channel}: {exc}"
            ) from None
        self._half, self._info = None, {}

    @property
    def connected(self) -> bool:
        return self._bus is not None

    def _where(self) -> tuple[str, str]:
        return (f"{self.interface} channel {self.channel}",
                "is the box powered, the bus terminated, the bit rate right and its base id "
                f"0x{self.codec.base_id:03x}?")

    def _disconnect(self) -> None:
        bus, self._bus = self._bus, None
        if bus is not None:
            with contextlib.suppress(can.CanError, OSError):
                bus.shutdown()

