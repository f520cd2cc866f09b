"""``can://INTERFACE/CHANNEL?bitrate=…&stream=0|1&base_id=0x110``: the interface box on a CAN
bus (``ecp210.dbc``, ``docs/protocol.md`` sections 4 and 7).

Any python-can interface: ``can://socketcan/can0``, ``can://virtual/rig`` (in-process),
``can://slcan//dev/ttyACM0`` (the channel is everything after the interface's slash; slcan uses
:class:`~ecp210.drivers.slcan.BufferedSlcanBus`, python-can's slcan with a faster reader).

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

from ecp210.drivers import URL_FORMS
from ecp210.drivers.base import DriverBase, RawSample, RigInfo, Status
from ecp210.drivers.boxstream import BoxStream, TickFields
from ecp210.drivers.canmsg import CanCodec
from ecp210.drivers.canurl import OWN_OPTIONS, missing_sdk, parse_can_url, quiet_python_can
from ecp210.drivers.protocol import FAULT_CODES, PROTOCOL_STREAM, PROTOCOL_VERSION, Unwrap
from ecp210.drivers.serial import HANDSHAKE_TIMEOUT, HANDSHAKE_TRIES, check_port
from ecp210.drivers.settings import DriverSettings
from ecp210.drivers.slcan import BufferedSlcanBus
from ecp210.errors import (
    ConfigError,
    DriverConfigError,
    DriverError,
    DriverInitializationError,
    ProtocolError,
)


class CanDriver(DriverBase, BoxStream):
    """Host side of the CAN protocol; see the module docstring."""

    scheme = "can"
    url_form = URL_FORMS["can"]
    options: ClassVar[dict[str, str]] = {
        **OWN_OPTIONS, "bitrate": "CAN bit rate (bit/s)",
        "data_bitrate": "CAN FD data phase bit rate (bit/s)", "fd": "CAN FD (0/1)",
        "receive_own_messages": "python-can: also receive what this bus sends (0/1)"}
    checks_options = True

    def __init__(self, url: str, settings: DriverSettings | None = None, period: float = 1e-3,
                 interface: str = "virtual", channel: str = "rig",
                 bus_kwargs: dict[str, Any] | None = None, *, stream: bool = False,
                 base_id: int | None = None) -> None:
        super().__init__(url, settings, period)
        self.interface = interface
        self.channel = channel
        self.bus_kwargs = bus_kwargs or {}
        self.stream = stream
        self.version = PROTOCOL_STREAM if stream else PROTOCOL_VERSION
        """The protocol version asked for in HELLO."""
        self.clocks = ("hardware", "realtime") if stream else ("realtime",)
        try:
            self.codec = CanCodec(base_id)
        except ConfigError as exc:
            raise DriverConfigError(f"driver URL {url!r}: {exc}") from None
        self._bus: can.BusABC | None = None
        self._poll_seq = 0
        self._cmd_seq = 0
        self._time = Unwrap(24)
        self._stream_init()
        self._half: tuple[dict[str, Any], bytes] | None = None
        """A TICK whose TICK_STATUS has not come yet."""
        ids = self.codec.ids
        self._id_sample, self._id_status, self._id_fault = (ids["SAMPLE"], ids["STATUS"],
                                                            ids["FAULT"])

    @classmethod
    def from_url(cls, url: str, location: str, options: dict[str, str], *,
                 settings: DriverSettings, period: float) -> CanDriver:
        interface, channel, kwargs, stream, base_id = parse_can_url(url, location, options,
                                                                    period)
        return cls(url, settings, period, interface, channel, kwargs, stream=stream,
                   base_id=base_id)

    def _send(self, frame: tuple[int, bytes]) -> None:
        fid, data = frame
        try:
            self._bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        except can.CanOperationError as exc:
            raise DriverError(f"{self.url}: cannot send on {self.interface} channel "
                              f"{self.channel}: {exc}") from None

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

    def _open_internal(self) -> RigInfo:
        names = ["FAULT", "SAMPLE", "STATUS", "INFO", "INFO_ENC", "INFO_DAC", "INFO_NAME"]
        if self.stream:
            names += ["TICK", "TICK_STATUS"]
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
        try:
            info = self._handshake()
            if self.stream:
                self._send(self.codec.encode("STREAM", {"Period": round(self.period * 1e6)}))
            return info
        except BaseException:
            self._close_internal()
            raise

    def _handshake(self) -> RigInfo:
        version = self.version
        hello = self.codec.encode("HELLO", {"Version": version,
                                            "Watchdog": round(self.settings.watchdog * 1e6)})
        for _ in range(HANDSHAKE_TRIES):
            self._send(hello)
            got: dict[str, dict[str, Any]] = {}
            deadline = time.monotonic() + HANDSHAKE_TIMEOUT
            while len(got) < 4 and (m := self._recv(deadline)) is not None:
                name, sig, _ = m
                if name == "FAULT":
                    if self._note_fault(sig) == "version":
                        hint = ("; it cannot stream: use stream=0 to poll it (protocol 1)"
                                if self.stream else "")
                        raise DriverInitializationError(
                            f"{self.url}: rig rejected protocol version {version} "
                            f"(it speaks {sig['Info']}){hint}")
                elif name.startswith("INFO"):
                    got[name] = sig
            if len(got) == 4:
                rig = got["INFO"]["Version"]
                if rig != version:
                    raise DriverInitializationError(
                        f"{self.url}: protocol version mismatch: rig speaks {rig}, host "
                        f"speaks {version}")
                enc, dac = got["INFO_ENC"], got["INFO_DAC"]
                return RigInfo(rig, enc["CountsPerM1"], enc["CountsPerM2"],
                               dac["NewtonsPerCount"], dac["ForceLimit"],
                               got["INFO"]["Watchdog"] / 1e6,
                               self.codec.name_of(got["INFO_NAME"]))
        raise DriverInitializationError(
            f"{self.url}: no INFO from the rig on {self.interface} channel {self.channel} after "
            f"{HANDSHAKE_TRIES} HELLOs ({HANDSHAKE_TIMEOUT:g} s each); is the box powered, "
            f"the bus terminated, the bit rate right and its base id 0x{self.codec.base_id:03x}?")

    def _read_internal(self, timeout: float) -> RawSample | None:
        if self.stream:
            return self._read_stream(timeout)
        self._poll_seq += 1
        want = self._poll_seq & 0xFFFF
        deadline = time.monotonic() + timeout
        self._send(self.codec.encode("POLL", {"Seq": want}))
        sample: tuple[dict[str, Any], bytes] | None = None
        while (m := self._recv(deadline)) is not None:
            name, sig, data = m
            if name == "SAMPLE":
                if sig["Seq8"] == want & 0xFF:
                    sample = (sig, data)
                else:
                    self.note_error("gap")
            elif name == "STATUS":
                if sig["Seq"] != want:
                    continue  # the second half of a late answer, already counted
                if sample is None or not self.codec.pair_ok(sample[1], data):
                    self.note_error("crc")
                    sample = None
                    continue
                t_us = self._time(sig["RigTime"])
                if t_us is None:  # older than the last sample: out of order, not fresh
                    self.note_error("gap")
                    return None
                s = sample[0]
                status = self.codec.flags(s)
                if sig["CmdSeq"] != self._cmd_seq & 0xFFFF:
                    self.note_error("gap")
                    status |= Status.CMD_LOST
                return RawSample(self._poll_seq, t_us * 1e-6, s["Enc1"], s["Enc2"], status)
            elif name == "FAULT":
                self._note_fault(sig)
        self.note_error("timeout")
        return None

    def _next_frame(self, deadline: float) -> TickFields | None:
        """The next TICK + TICK_STATUS pair whose check byte holds (``BoxStream``)."""
        while (m := self._recv(deadline)) is not None:
            name, sig, data = m
            if name == "TICK":
                self._half = (sig, data)
            elif name == "TICK_STATUS":
                tick, self._half = self._half, None
                if tick is None or tick[0]["Seq8"] != sig["Seq"] & 0xFF \
                        or not self.codec.pair_ok(tick[1], data):
                    self.note_error("crc")
                    continue
                s = tick[0]
                return (sig["Seq"], sig["CmdSeq"], sig["RigTime"], s["Enc1"], s["Enc2"],
                        self.codec.flags(s), time.monotonic_ns())
            elif name == "FAULT":
                self._note_fault(sig)
        return None

    def _note_fault(self, sig: dict[str, Any]) -> str:
        """Keep a FAULT message's reason; returns its name."""
        name = FAULT_CODES.get(sig["Code"], "other")
        self.rig_fault = f"{name} (info {sig['Info']})"
        return name

    def _write_internal(self, counts: int, enable: bool) -> None:
        self._cmd_seq = self._tick_seq if self.stream else self._cmd_seq + 1
        self._send(self.codec.cmd(self._cmd_seq & 0xFFFF, counts, enable))

    def _close_internal(self) -> None:
        bus, self._bus = self._bus, None
        if bus is None:
            return
        if self.stream:
            with contextlib.suppress(can.CanError, OSError):  # the CMD 0 N went out before
                bus.send(can.Message(arbitration_id=self.codec.ids["STREAM"],
                                     data=self.codec.encode("STREAM", {"Period": 0})[1],
                                     is_extended_id=False))
        with contextlib.suppress(can.CanError, OSError):
            bus.shutdown()
