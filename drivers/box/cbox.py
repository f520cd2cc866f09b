"""The C core of ``firmware/`` in this process: its host port (``make -C firmware host``) through
ctypes.

The host port's HAL is a struct this module fills before each call (clock, raw encoder counters,
E-stop and limit inputs) and drains after it (DAC, amplifier enable, serial bytes, CAN frames),
so the protocol logic that runs is the C code a board runs. The library holds one box: a new
:class:`CBox` re-initialises it (one per process at a time).
"""

from __future__ import annotations

import ctypes
import os
from dataclasses import dataclass
from pathlib import Path

from ecp210.drivers.canmsg import default_base_id
from ecp210.errors import ConfigError

LIBRARY = Path(__file__).resolve().parents[2] / "firmware" / "build" / "host" / "libecp210box.so"
"""Where ``make -C firmware host`` puts the library (``ECP210_BOX_LIB`` overrides it)."""
WIRE_SERIAL, WIRE_CAN = 1, 2
NAME_LEN = 16
UNBOUNDED = 0xFFFFFFFF
"""A transmit queue's room that never runs out (:attr:`CBox.tx_room`'s default)."""


class _Config(ctypes.Structure):
    _fields_ = [("counts_per_m1", ctypes.c_float), ("counts_per_m2", ctypes.c_float),
                ("newtons_per_count", ctypes.c_float), ("force_limit", ctypes.c_float),
                ("max_counts", ctypes.c_int16), ("watchdog_us", ctypes.c_uint32),
                ("enc_bits", ctypes.c_uint8), ("name", ctypes.c_char * NAME_LEN)]


class _CanFrame(ctypes.Structure):
    _fields_ = [("id_lo", ctypes.c_uint8), ("id_hi", ctypes.c_uint8), ("dlc", ctypes.c_uint8),
                ("pad", ctypes.c_uint8), ("data", ctypes.c_uint8 * 8)]


class _Io(ctypes.Structure):
    _fields_ = [("now_us", ctypes.c_uint32), ("enc_raw", ctypes.c_uint32 * 2),
                ("tx_room", ctypes.c_uint32), ("estop_open", ctypes.c_uint8),
                ("limit", ctypes.c_uint8),
                ("dac", ctypes.c_int16), ("amp_enabled", ctypes.c_uint8),
                ("pad", ctypes.c_uint8 * 3), ("tx_len", ctypes.c_uint32),
                ("can_len", ctypes.c_uint32), ("overflow", ctypes.c_uint32),
                ("tx", ctypes.c_uint8 * 8192), ("can", _CanFrame * 64),
                ("watchdog_resets", ctypes.c_uint32)]


class _State(ctypes.Structure):
    _fields_ = [("session", ctypes.c_uint8), ("enabled", ctypes.c_uint8),
                ("saturated", ctypes.c_uint8), ("latched", ctypes.c_uint8),
                ("dac", ctypes.c_int16), ("cmd_seq", ctypes.c_uint16),
                ("watchdog_us", ctypes.c_uint32), ("last_cmd_us", ctypes.c_uint32),
                ("trips", ctypes.c_uint32), ("commands", ctypes.c_uint32),
                ("ignored", ctypes.c_uint32), ("samples", ctypes.c_uint32),
                ("frames", ctypes.c_uint32), ("crc_errors", ctypes.c_uint32),
                ("bad_frames", ctypes.c_uint32), ("enc", ctypes.c_int32 * 2),
                ("version", ctypes.c_uint16), ("tick_seq", ctypes.c_uint16),
                ("stream_us", ctypes.c_uint32), ("next_us", ctypes.c_uint32),
                ("ticks", ctypes.c_uint32), ("tx_dropped", ctypes.c_uint32)]


@dataclass(frozen=True)
class BoxState:
    """The C box's state after a call."""

    session: bool
    enabled: bool
    saturated: bool
    latched: int
    """Latched status bits (WATCHDOG, or FAULT | ESTOP); 0 = armed."""
    dac: int
    """Held command (DAC counts) -- 0 while disabled or latched."""
    cmd_seq: int
    watchdog_us: int
    trips: int
    commands: int
    """Valid CMDs within a session."""
    ignored: int
    """Valid CMDs outside a session and STREAMs outside a version 2 session."""
    samples: int
    """POLLs answered."""
    frames: int
    """Serial frames with a valid CRC and layout."""
    crc_errors: int
    bad_frames: int
    """Serial frames dropped for anything but the CRC, and rig -> host frames sent to it."""
    enc: tuple[int, int]
    """Extended 32-bit positions (counts)."""
    version: int
    """The session's protocol version (1 without a session)."""
    tick_seq: int
    """Seq of the next TICK (v2)."""
    stream_us: int
    """Stream period in force (µs; 0: not streaming)."""
    next_us: int
    """Latch instant of the next TICK (rig clock, µs, wraps at 2^32)."""
    ticks: int
    """TICKs sent since power-up."""
    tx_dropped: int
    """Serial frames that did not fit the transmit queue (each dropped whole, then reported)."""


_lib: ctypes.CDLL | None = None


def library() -> ctypes.CDLL:
    """The host library, loaded once; a one-line error naming the path when it is missing."""
    global _lib
    if _lib is None:
        path = Path(os.environ.get("ECP210_BOX_LIB", LIBRARY))
        if not path.is_file():
            raise ConfigError(f"C firmware: {path} not found; build it with "
                              f"`make -C firmware host`")
        lib = ctypes.CDLL(str(path))
        lib.host_power_up.argtypes = (ctypes.POINTER(_Config), ctypes.c_uint)
        lib.host_hardware.restype = ctypes.c_bool
        lib.fw_serial_rx.argtypes = (ctypes.c_char_p, ctypes.c_size_t)
        lib.fw_can_rx.argtypes = (ctypes.c_uint16, ctypes.c_char_p, ctypes.c_uint8)
        lib.host_state.argtypes = (ctypes.POINTER(_State),)
        for f in (lib.host_power_up, lib.fw_service, lib.fw_serial_rx, lib.fw_can_rx,
                  lib.host_state):
            f.restype = None
        lib.can_link_set_base.argtypes = (ctypes.c_uint16,)
        lib.can_link_set_base.restype = ctypes.c_bool
        lib.can_link_base.restype = ctypes.c_uint16
        _lib = lib
    return _lib


class CBox:
    """The C box: set its inputs, call it, collect what it sent.

    Parameters
    ----------
    counts_per_m1, counts_per_m2, newtons_per_count, force_limit
        The scales INFO reports (float32 on the wire, as in the box).
    max_counts
        The force limit in DAC counts (commands are clipped to it).
    watchdog_us
        Default watchdog period (µs).
    name
        Box name in INFO (at most 16 UTF-8 bytes).
    enc_bits
        Width of the emulated hardware counters (16 exercises the core's wrap handling).
    wires
        ``WIRE_SERIAL`` and/or ``WIRE_CAN``: where the box reports its own faults.
    can_base
        The CAN base id (``can_link_set_base``; default: the DBC's ``BaseId``).
    """

    def __init__(self, *, counts_per_m1: float, counts_per_m2: float,
                 newtons_per_count: float, force_limit: float, max_counts: int,
                 watchdog_us: int, name: str, enc_bits: int = 16,
                 wires: int = WIRE_SERIAL, now_us: int = 0, can_base: int | None = None) -> None:
        if enc_bits not in (16, 32):
            raise ConfigError(f"C firmware: enc_bits = {enc_bits}; allowed: 16 or 32")
        raw = name.encode("utf-8")
        if len(raw) > NAME_LEN:
            raise ConfigError(f"C firmware: name {name!r} is longer than {NAME_LEN} bytes")
        self._lib = library()
        self.io = _Io.in_dll(self._lib, "host_io")
        self.bits = enc_bits
        self._mask = (1 << enc_bits) - 1
        self._state = _State()
        ctypes.memset(ctypes.addressof(self.io), 0, ctypes.sizeof(_Io))
        self.io.now_us = now_us & 0xFFFFFFFF
        self.io.tx_room = UNBOUNDED
        cfg = _Config(counts_per_m1, counts_per_m2, newtons_per_count, force_limit,
                      max_counts, watchdog_us, enc_bits, raw)
        self._lib.host_power_up(ctypes.byref(cfg), wires)
        base = default_base_id() if can_base is None else can_base
        if not self._lib.can_link_set_base(base):
            raise ConfigError(f"C firmware: CAN base id 0x{base:x} refused (ids beyond 0x7ff)")

    def inputs(self, now_us: int, enc1: int, enc2: int, *, estop: bool = False,
               limit: bool = False) -> None:
        """Clock (µs, wrapped to 32 bit), positions (counts; the counters see them modulo
        their width), E-stop loop open, limit switch active."""
        io = self.io
        io.now_us = now_us & 0xFFFFFFFF
        io.enc_raw[0] = enc1 & self._mask
        io.enc_raw[1] = enc2 & self._mask
        io.estop_open = estop
        io.limit = limit

    @property
    def tx_room(self) -> int:
        """Bytes the serial transmit queue can take (each frame sent comes off it; one that
        does not fit is dropped, counted and reported by the core). The caller's model of
        the line sets it before a call; default :data:`UNBOUNDED`."""
        return int(self.io.tx_room)

    @tx_room.setter
    def tx_room(self, n: int) -> None:
        self.io.tx_room = min(n, UNBOUNDED)

    def service(self) -> None:
        """One pass of the box's main loop (encoders, E-stop, watchdog)."""
        self._lib.fw_service()

    def hardware(self) -> bool:
        """The box's independent hardware at the clock of :meth:`inputs`, whether or not its
        main loop runs: its hardware watchdog, past its period since the last completed
        :meth:`service`, resets the box (enable low, zero code, the firmware started again,
        which reports the reset). Returns whether it fired."""
        return bool(self._lib.host_hardware())

    @property
    def watchdog_resets(self) -> int:
        """Resets by the hardware watchdog since this box was made."""
        return int(self.io.watchdog_resets)

    def serial(self, data: bytes) -> None:
        """Bytes arriving on the serial line."""
        self._lib.fw_serial_rx(data, len(data))

    def can(self, frame_id: int, data: bytes) -> None:
        """One CAN frame arriving."""
        self._lib.fw_can_rx(frame_id, data, len(data))

    @property
    def dac(self) -> int:
        """The DAC output now (counts)."""
        return int(self.io.dac)

    @property
    def amp_enabled(self) -> bool:
        """The amplifier enable output now."""
        return bool(self.io.amp_enabled)

    def sent(self) -> bytes:
        """Serial bytes sent since the last call."""
        io = self.io
        n = io.tx_len
        out = ctypes.string_at(ctypes.addressof(io) + _Io.tx.offset, n)
        io.tx_len = 0
        return out

    def sent_can(self) -> list[tuple[int, bytes]]:
        """CAN frames ``(id, data)`` sent since the last call."""
        io = self.io
        out = [(f.id_lo | f.id_hi << 8, bytes(f.data[:f.dlc])) for f in io.can[:io.can_len]]
        io.can_len = 0
        return out

    def state(self) -> BoxState:
        s = self._state
        self._lib.host_state(ctypes.byref(s))
        return BoxState(bool(s.session), bool(s.enabled), bool(s.saturated), s.latched, s.dac,
                        s.cmd_seq, s.watchdog_us, s.trips, s.commands, s.ignored, s.samples,
                        s.frames, s.crc_errors, s.bad_frames, (s.enc[0], s.enc[1]), s.version,
                        s.tick_seq, s.stream_us, s.next_us, s.ticks, s.tx_dropped)
