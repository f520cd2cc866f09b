"""CAN protocol of the interface box: the messages of ``ecp210.dbc``, encoded and decoded with
cantools, plus the check bytes that protect CMD and the SAMPLE/STATUS and TICK/TICK_STATUS pairs.

Every id is a base id plus the message's fixed offset; the DBC holds the ids for its default
base (its ``BaseId`` attribute, 0x110: CANopen's unused range 0x101-0x180), and
:class:`CanCodec` moves them all to another base (``can://...?base_id=``).

The check byte is the low byte of CRC-16/CCITT-FALSE (as on the serial line): CAN's own CRC
covers the bus, but not an slcan adapter's serial link, where a byte can change unnoticed. CMD
and ZERO (protocol 3) carry one, so a garbled line neither moves the carts nor zeroes them.
"""

from __future__ import annotations

import binascii
import functools
from pathlib import Path
from typing import Any

import cantools

from ecp210.drivers.base import Status
from ecp210.errors import ConfigError, ProtocolError

DBC_PATH = Path(__file__).with_name("ecp210.dbc")

FLAG_SIGNALS = (("Enabled", Status.ENABLED), ("Watchdog", Status.WATCHDOG),
                ("Limit", Status.LIMIT), ("Saturated", Status.SATURATED),
                ("Estop", Status.ESTOP), ("Fault", Status.FAULT))
"""SAMPLE's flag signals and the Status bits they carry."""


@functools.cache
def database() -> Any:
    """The DBC, loaded once."""
    return cantools.database.load_file(str(DBC_PATH))


def default_base_id() -> int:
    """The DBC's ``BaseId``: the base id its message ids are written for."""
    return int(database().dbc.attributes["BaseId"].value)


def check_base_id(base_id: int) -> int:
    """``base_id`` if every id of the protocol fits in 11 bits on it, else ConfigError."""
    db = database()
    default = default_base_id()
    span = max(m.frame_id for m in db.messages) - default
    if not 0 <= base_id <= 0x7FF - span:
        raise ConfigError(f"CAN base id 0x{base_id:x}: must be 0x000 to 0x{0x7FF - span:03x} "
                          f"(the ids run from the base to base + 0x{span:x}); default "
                          f"0x{default:03x}")
    return base_id


def check_byte(data: bytes) -> int:
    """Low byte of CRC-16/CCITT-FALSE."""
    return binascii.crc_hqx(data, 0xFFFF) & 0xFF


def low24(counts: int) -> int:
    """The low 24 bits of a 32-bit count, signed: what a CAN ``Enc`` signal carries."""
    return (counts + 0x80_0000) % 0x100_0000 - 0x80_0000


def reserved_mask(message: Any) -> int:
    """The data bits (little-endian integer of the payload) that no signal of ``message``
    covers: reserved, sent as 0. Little-endian (Intel) signals only, as in ``ecp210.dbc``."""
    used = 0
    for sig in message.signals:
        used |= ((1 << sig.length) - 1) << sig.start
    return ((1 << (8 * message.length)) - 1) & ~used


class CanCodec:
    """Encode/decode the ecp210 messages; ids and lengths come from the DBC, moved to
    ``base_id`` (default: the DBC's ``BaseId``)."""

    def __init__(self, base_id: int | None = None) -> None:
        db = database()
        default = default_base_id()
        self.base_id = default if base_id is None else check_base_id(base_id)
        shift = self.base_id - default
        self.by_name = {m.name: m for m in db.messages}
        self.ids = {m.name: m.frame_id + shift for m in db.messages}
        self.by_id = {m.frame_id + shift: m for m in db.messages}
        self._cmd_check = self.by_name["CMD"].get_signal_by_name("Check").start // 8
        self._zero_check = self.by_name["ZERO"].get_signal_by_name("Check").start // 8
        self._status_check = self.by_name["STATUS"].get_signal_by_name("Check").start // 8
        self._reserved = {self.ids[n]: reserved_mask(self.by_name[n])
                          for n in ("SAMPLE", "TICK")}
        """SAMPLE / TICK bits 14-15: reserved status bits (``docs/protocol.md``), a bad frame
        if set."""

    def encode(self, name: str, values: dict[str, Any]) -> tuple[int, bytes]:
        """``(id, data)`` of message ``name`` from raw (unscaled) signal values."""
        return self.ids[name], self.by_name[name].encode(values, scaling=False, strict=True)

    def decode(self, frame_id: int, data: bytes) -> tuple[str, dict[str, Any]] | None:
        """``(name, signals)``; None for an id that is not ours; ProtocolError if malformed."""
        m = self.by_id.get(frame_id)
        if m is None:
            return None
        if len(data) != m.length:
            raise ProtocolError(f"CAN {m.name} (0x{frame_id:03x}) with {len(data)} data bytes, "
                                f"expected {m.length}")
        reserved = self._reserved.get(frame_id, 0)
        if reserved and int.from_bytes(data, "little") & reserved:
            raise ProtocolError(f"CAN {m.name} (0x{frame_id:03x}) sets reserved bits: "
                                f"{bytes(data).hex()}")
        return m.name, m.decode(bytes(data), decode_choices=False, scaling=False)

    # -- host to rig -------------------------------------------------------------------------

    def cmd(self, seq: int, counts: int, enable: bool) -> tuple[int, bytes]:
        fid, data = self.encode("CMD", {"Seq": seq, "Force": counts, "Enable": int(enable),
                                        "Check": 0})
        out = bytearray(data)
        out[self._cmd_check] = check_byte(data[:self._cmd_check])
        return fid, bytes(out)

    def cmd_ok(self, data: bytes) -> bool:
        """The CMD's check byte matches."""
        return data[self._cmd_check] == check_byte(data[:self._cmd_check])

    def zero(self, seq: int) -> tuple[int, bytes]:
        """ZERO (protocol 3) with its check byte."""
        fid, data = self.encode("ZERO", {"Seq": seq, "Check": 0})
        n = self._zero_check
        return fid, data[:n] + bytes((check_byte(data[:n]),)) + data[n + 1:]

    def zero_ok(self, data: bytes) -> bool:
        """The ZERO's check byte matches."""
        return data[self._zero_check] == check_byte(data[:self._zero_check])

    # -- rig to host -------------------------------------------------------------------------

    def zeroed(self, seq: int, result: int, enc1: int, enc2: int) -> tuple[int, bytes]:
        """ZEROED answering the ZERO ``seq`` (positions as the 24-bit wire carries them)."""
        return self.encode("ZEROED", {"Seq8": seq & 0xFF, "Result": result,
                                      "Enc1": low24(enc1), "Enc2": low24(enc2)})

    def sample(self, seq: int, cmd_seq: int, t_us: int, enc1: int, enc2: int,
               status: int, names: tuple[str, str] = ("SAMPLE", "STATUS"),
               ) -> tuple[tuple[int, bytes], tuple[int, bytes]]:
        """SAMPLE then STATUS answering the POLL ``seq`` (``names`` = ``("TICK",
        "TICK_STATUS")``: the stream's pair, ``seq`` the box's sample counter)."""
        values = {name: int(bool(status & bit)) for name, bit in FLAG_SIGNALS}
        values.update(Seq8=seq & 0xFF, Enc1=enc1, Enc2=enc2)
        s = self.encode(names[0], values)
        fid, st = self.encode(names[1], {"Seq": seq & 0xFFFF, "CmdSeq": cmd_seq,
                                         "RigTime": t_us & 0xFFFFFF, "Check": 0})
        out = bytearray(st)
        out[self._status_check] = check_byte(s[1] + st[:self._status_check])
        return s, (fid, bytes(out))

    def heartbeat(self, version: int, status: int, streaming: bool, cmd_seq: int, t_us: int,
                  counter: int) -> tuple[int, bytes]:
        """The box's HEARTBEAT (``version`` 0: no session)."""
        values = {name: int(bool(status & bit)) for name, bit in FLAG_SIGNALS}
        values.update(Version=version, Streaming=int(streaming), CmdSeq=cmd_seq,
                      RigTime=t_us & 0xFFFFFF, Counter=counter & 0xFF)
        return self.encode("HEARTBEAT", values)

    def pair_ok(self, sample: bytes, status: bytes) -> bool:
        """The STATUS's check byte covers this SAMPLE and itself."""
        n = self._status_check
        return status[n] == check_byte(bytes(sample) + bytes(status[:n]))

    @staticmethod
    def flags(signals: dict[str, Any]) -> int:
        """Status bits of a decoded SAMPLE."""
        return sum(int(bit) for name, bit in FLAG_SIGNALS if signals[name])

    def info(self, version: int, counts_per_m1: float, counts_per_m2: float,
             newtons_per_count: float, force_limit: float, watchdog_us: int,
             name: str) -> list[tuple[int, bytes]]:
        """The four INFO messages answering a HELLO."""
        raw = name.encode("utf-8")[:8].ljust(8, b"\x00")
        return [self.encode("INFO", {"Version": version, "Watchdog": watchdog_us}),
                self.encode("INFO_ENC", {"CountsPerM1": counts_per_m1,
                                         "CountsPerM2": counts_per_m2}),
                self.encode("INFO_DAC", {"NewtonsPerCount": newtons_per_count,
                                         "ForceLimit": force_limit}),
                self.encode("INFO_NAME", {f"Name{i}": b for i, b in enumerate(raw)})]

    @staticmethod
    def name_of(signals: dict[str, Any]) -> str:
        """The name of a decoded INFO_NAME (raw values): its byte signals ``Name0`` ..
        ``Name7`` (the name's bytes, first character in byte 0) joined, NUL padding dropped."""
        raw = bytes(signals[f"Name{i}"] for i in range(8))
        return raw.rstrip(b"\x00").decode("utf-8", "replace")
