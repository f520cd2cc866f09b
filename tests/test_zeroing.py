"""Zeroing the encoders (protocol version 3, ``docs/protocol.md`` section 8): the CAN wire's
ZERO and ZEROED spoken to the Python box and the C firmware in raw frames, and the host's
``[driver] zero_on_open`` on every backend that can zero (``serial://`` and ``can://`` with
either box, ``sim://``): after the open the positions read 0 where the carts rest, and the box
keeps that zero for the next session."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import can
import pytest
from firmware_build import build

from ecp210.drivers import open_driver
from ecp210.drivers.box.can_emulator import CanEmulator
from ecp210.drivers.box.cfirmware import CCanEmulator, CFirmware, CSerialEmulator
from ecp210.drivers.box.emulator import SerialEmulator
from ecp210.drivers.box.firmware import Firmware
from ecp210.drivers.canmsg import CanCodec
from ecp210.drivers.protocol import (
    DELIMITER,
    PROTOCOL_STREAM,
    PROTOCOL_VERSION,
    PROTOCOL_ZERO,
    Deframer,
    Hello,
    Poll,
    SampleFrame,
    decode,
    encode,
)
from ecp210.drivers.settings import DriverSettings
from ecp210.errors import DriverConfigError, DriverInitializationError
from ecp210.sim.settings import PlantSettings

pytestmark = pytest.mark.realtime

AT = 0.02
"""Where both carts rest at power-up (m from the box's origin): the spring between them slack."""
PLANT = PlantSettings(x1_0=AT, x2_0=AT)
codec = CanCodec()


class RawCan:
    """A host speaking CAN frames to a box on python-can's virtual bus, nothing else."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)

    def send(self, frame: tuple[int, bytes]) -> None:
        self.bus.send(can.Message(arbitration_id=frame[0], data=frame[1], is_extended_id=False))

    def answer(self, name: str, timeout: float = 2.0) -> dict[str, Any] | None:
        """The signals of the box's next ``name`` message within ``timeout`` s, or None."""
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            msg = self.bus.recv(left)
            if msg is not None and msg.arbitration_id == codec.ids[name]:
                return codec.decode(msg.arbitration_id, bytes(msg.data))[1]
        return None

    def hello(self, version: int) -> dict[str, Any] | None:
        self.send(codec.encode("HELLO", {"Version": version, "Watchdog": 300_000}))
        return self.answer("INFO")

    def positions(self, seq: int) -> tuple[int, int]:
        self.send(codec.encode("POLL", {"Seq": seq}))
        sig = self.answer("SAMPLE")
        assert sig is not None
        return sig["Enc1"], sig["Enc2"]


@pytest.fixture(params=["python", "c"])
def raw(request: pytest.FixtureRequest, serve: Callable) -> Iterator[RawCan]:
    """The Python box or the C firmware's host build on the virtual bus, carts at :data:`AT`."""
    if request.param == "c":
        build("host")
    kind = CCanEmulator if request.param == "c" else CanEmulator
    serve(kind(PLANT, interface="virtual", channel=f"zero{request.param}"))
    host = RawCan(f"zero{request.param}")
    yield host
    host.bus.shutdown()


def test_a_can_zero_is_answered_and_later_samples_count_from_there(raw: RawCan) -> None:
    at = round(AT * 226_000)
    assert raw.hello(3) == {"Version": 3, "Watchdog": 300_000}
    fid, data = codec.zero(0x0107)
    raw.send((fid, data[:2] + bytes(((data[2] + 1) & 0xFF,))))  # a wrong check byte
    assert raw.answer("ZEROED", timeout=0.3) is None
    raw.send(codec.cmd(1, 0, True))
    raw.send((fid, data))
    assert raw.answer("ZEROED") == {"Seq8": 0x07, "Result": 1, "Enc1": at, "Enc2": at}
    raw.send(codec.cmd(2, 0, False))
    raw.send((fid, data))
    assert raw.answer("ZEROED") == {"Seq8": 0x07, "Result": 0, "Enc1": at, "Enc2": at}
    assert raw.positions(1) == (0, 0)
    for version in (PROTOCOL_VERSION, PROTOCOL_STREAM):  # ignored there; the zero kept
        raw.hello(version)
        raw.send(codec.zero(2))
        assert raw.answer("ZEROED", timeout=0.3) is None
        assert raw.positions(2) == (0, 0)
    raw.send(codec.encode("HELLO", {"Version": 4, "Watchdog": 0}))
    assert raw.answer("FAULT") == {"Code": 1, "Info": 3}  # it speaks up to 3


def box_url(kind: str, serve: Callable) -> tuple[str, dict[str, Any]]:
    """A box of ``kind`` with its carts at :data:`AT`: the driver URL and its keywords."""
    wire, _, firmware = kind.partition("-")
    if firmware == "c":
        build("host")
    if wire == "sim":
        return "sim://", {"plant": PLANT}
    if wire == "serial":
        return serve((CSerialEmulator if firmware == "c" else SerialEmulator)(PLANT)).url, {}
    channel = f"zeroed{firmware}"
    return serve((CCanEmulator if firmware == "c" else CanEmulator)(
        PLANT, interface="virtual", channel=channel)).url, {}


def read_still(url: str, zero: bool, **kwargs: Any) -> tuple[float, float, Any]:
    """Open ``url`` (zeroing or not), read ten samples at 0 N: the last positions and the
    driver."""
    settings = DriverSettings(watchdog=0.5, zero_on_open=zero)
    with open_driver(url, settings=settings, **kwargs) as d:
        for _ in range(10):
            s = d.read()
            d.write(0.0)
    return s.x1, s.x2, d


@pytest.mark.parametrize("kind", ["serial-python", "serial-c", "can-python", "can-c", "sim"])
def test_after_zero_on_open_the_positions_read_0_where_the_carts_rest(kind: str,
                                                                      serve: Callable) -> None:
    url, kwargs = box_url(kind, serve)
    assert read_still(url, False, **kwargs)[:2] == pytest.approx((AT, AT), abs=1e-5)
    x1, x2, d = read_still(url, True, **kwargs)
    assert (x1, x2) == (0.0, 0.0)
    assert d.zeroed == (round(AT * 226_000),) * 2
    assert any("encoders zeroed at open: cart 1 was at 0.02 m" in n for n in d.notes())
    if kind != "sim":  # the box keeps its zero for the next session, zeroing or not
        assert read_still(url, False)[:2] == (0.0, 0.0)


def test_a_box_that_cannot_zero_is_refused_with_the_setting_named(serve: Callable) -> None:
    em = SerialEmulator(PLANT)
    em.versions = (1, 2)  # a version 2 box
    serve(em)
    with pytest.raises(DriverInitializationError, match="zero_on_open = false"):
        read_still(em.url, True)
    with pytest.raises(DriverConfigError, match="cannot zero its encoders"):
        open_driver("quanser://0", settings=DriverSettings(zero_on_open=True))


def test_a_streamed_session_zeroes_before_its_stream_starts(serve: Callable) -> None:
    em = serve(SerialEmulator(PLANT))
    x1, x2, d = read_still(em.url + "?stream=1", True)
    assert (x1, x2) == (0.0, 0.0) and d.info.protocol == 3


@pytest.mark.parametrize("model", [Firmware, CFirmware])
def test_a_hardware_watchdog_reset_counts_positions_from_its_instant(model: type) -> None:
    """Sections 1 and 8, rule 13: a reset forgets the zero and positions count from the reset
    (the C core starts its encoders again; the Python model takes the counts then as zero)."""
    if model is CFirmware:
        build("host")
    fw = model(PLANT, protocol=PROTOCOL_ZERO)

    def position(t: float) -> tuple[int, int]:
        if isinstance(fw, CFirmware):
            out = fw.serial(t, DELIMITER + encode(Poll(1)))
            (s,) = [f for f in map(decode, Deframer().feed(out)) if isinstance(f, SampleFrame)]
            return s.enc1, s.enc2
        return fw.sample(t)[:2]

    if isinstance(fw, CFirmware):
        fw.serial(0.001, DELIMITER + encode(Hello(PROTOCOL_ZERO, 100_000)))
    else:
        fw.hello(0.001, 0.1)
    assert position(0.002) == (round(AT * 226_000),) * 2
    fw.hang(0.003)
    fw.advance(0.05)
    assert fw.resets == 1 and position(0.06) == (0, 0)
