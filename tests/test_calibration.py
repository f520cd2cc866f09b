"""Zeroing the encoders and storing their scales (protocol version 3, ``docs/protocol.md``
section 8): the CAN wire's ZERO, ZEROED and SCALES spoken to the Python box and the C firmware
in raw frames, and the host's ``[driver] zero_on_open`` and ``store_scales`` on every backend
that can (``serial://`` and ``can://`` with either box, ``sim://``): after the open the
positions read 0 where the carts rest and INFO reports the host's scales, and the box keeps
both for the next session."""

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
    Info,
    Poll,
    SampleFrame,
    Scales,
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
        """HELLO: its INFO, the rest of the INFO group consumed."""
        self.send(codec.encode("HELLO", {"Version": version, "Watchdog": 300_000}))
        info = self.answer("INFO")
        self.answer("INFO_NAME")
        return info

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


def test_can_scales_are_answered_by_the_info_group_and_a_bad_one_refused(raw: RawCan) -> None:
    raw.hello(3)
    raw.send(codec.encode("SCALES", {"CountsPerM1": 230_000.0, "CountsPerM2": 0.0}))
    assert raw.answer("INFO_ENC") == {"CountsPerM1": 230_000.0, "CountsPerM2": 0.0}
    raw.send(codec.encode("SCALES", {"CountsPerM1": -1.0, "CountsPerM2": 5e3}))
    assert raw.answer("FAULT") == {"Code": 255, "Info": 0}
    assert raw.answer("INFO_ENC") == {"CountsPerM1": 230_000.0, "CountsPerM2": 0.0}
    raw.send(codec.encode("HELLO", {"Version": 2, "Watchdog": 300_000}))
    assert raw.answer("INFO_ENC") == {"CountsPerM1": 230_000.0, "CountsPerM2": 0.0}  # kept
    raw.answer("INFO_NAME")
    raw.send(codec.encode("SCALES", {"CountsPerM1": 1e4, "CountsPerM2": 1e4}))
    assert raw.answer("INFO_ENC", timeout=0.3) is None  # a version 2 session: ignored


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


def read_still(url: str, **kwargs: Any) -> tuple[float, float, Any]:
    """Open ``url`` (``kwargs``: [driver] settings, then the backend's keywords), read ten
    samples at 0 N: the last positions and the driver."""
    settings = DriverSettings(watchdog=0.5, read_timeout=0.4, max_errors=1000, **{
        k: kwargs.pop(k) for k in list(kwargs) if k in DriverSettings.__dataclass_fields__})
    with open_driver(url, settings=settings, **kwargs) as d:
        for _ in range(10):
            s = d.read()
            d.write(0.0)
    return s.x1, s.x2, d


@pytest.mark.parametrize("kind", ["serial-python", "serial-c", "can-python", "can-c", "sim"])
def test_after_zero_on_open_the_positions_read_0_where_the_carts_rest(kind: str,
                                                                      serve: Callable) -> None:
    url, kwargs = box_url(kind, serve)
    assert read_still(url, **kwargs)[:2] == pytest.approx((AT, AT), abs=1e-5)
    x1, x2, d = read_still(url, zero_on_open=True, **kwargs)
    assert (x1, x2) == (0.0, 0.0)
    assert d.zeroed == (round(AT * 226_000),) * 2
    assert any("encoders zeroed at open: cart 1 was at 0.02 m" in n for n in d.notes())
    if kind != "sim":  # the box keeps its zero for the next session, zeroing or not
        assert read_still(url)[:2] == (0.0, 0.0)


@pytest.mark.parametrize("kind", ["serial-python", "serial-c", "can-python", "can-c", "sim"])
def test_store_scales_makes_info_report_the_configs_scales(kind: str, serve: Callable) -> None:
    """The host's scales in the box (float32), used for this run's positions, and reported to
    a later session that does not send them."""
    url, kwargs = box_url(kind, serve)
    scales = {"counts_per_m1": 200_000.1, "counts_per_m2": 250_000.0}
    x1, x2, d = read_still(url, store_scales=True, **scales, **kwargs)
    want = Scales.of(*scales.values())
    assert (d.info.counts_per_m1, d.info.counts_per_m2) == tuple(want)
    assert (x1, x2) == pytest.approx((AT * 226_000 / want[0], AT * 226_000 / want[1]),
                                     abs=1e-5)  # the plant's encoders, the config's scale
    if kind != "sim":
        later = read_still(url)[2].info
        assert (later.counts_per_m1, later.counts_per_m2) == tuple(want)


@pytest.mark.parametrize("setting", ["zero_on_open", "store_scales"])
def test_a_box_that_cannot_is_refused_with_the_settings_named(serve: Callable,
                                                              setting: str) -> None:
    em = SerialEmulator(PLANT)
    em.versions = (1, 2)  # a version 2 box
    serve(em)
    with pytest.raises(DriverInitializationError,
                       match=r"set \[driver\] zero_on_open and store_scales = false"):
        read_still(em.url, **{setting: True})
    with pytest.raises(DriverConfigError, match=f"{setting}: quanser:// cannot zero"):
        open_driver("quanser://0", settings=DriverSettings(**{setting: True}))


def test_scales_a_box_does_not_store_are_one_line_naming_both(serve: Callable) -> None:
    """Outside the box's range: a configuration error before anything is sent; a box whose
    INFO does not report them (here one that refuses every SCALES): the open fails."""
    with pytest.raises(DriverConfigError, match=r"counts_per_m1 = 500, .* stores 1000 to 1e"):
        open_driver("sim://", settings=DriverSettings(store_scales=True, counts_per_m1=500.0))
    em = SerialEmulator(PLANT)
    em.firmware.store_scales = lambda *_: False  # type: ignore[method-assign]
    serve(em)
    with pytest.raises(DriverInitializationError,
                       match=r"did not store the encoder scales 230000, 226000 .*reports 226000"):
        read_still(em.url, store_scales=True, counts_per_m1=230_000.0)


def test_a_streamed_session_zeroes_before_its_stream_starts(serve: Callable) -> None:
    em = serve(SerialEmulator(PLANT))
    x1, x2, d = read_still(em.url + "?stream=1", zero_on_open=True)
    assert (x1, x2) == (0.0, 0.0) and d.info.protocol == 3


@pytest.mark.parametrize("model", [Firmware, CFirmware])
def test_a_hardware_watchdog_reset_forgets_the_zero_and_the_stored_scales(model: type) -> None:
    """Sections 1 and 8, rules 13 and 14: after a reset positions count from its instant (the
    C core starts its encoders again; the Python model takes the counts then as zero) and
    INFO reports the box's own scales again."""
    if model is CFirmware:
        build("host")
    fw = model(PLANT, protocol=PROTOCOL_ZERO)

    def frames(t: float, frame: object) -> list[object]:
        """The C box's answer to ``frame``, decoded."""
        return list(map(decode, Deframer().feed(fw.serial(t, DELIMITER + encode(frame)))))

    def position(t: float) -> tuple[int, int]:
        if isinstance(fw, CFirmware):
            (s,) = [f for f in frames(t, Poll(1)) if isinstance(f, SampleFrame)]
            return s.enc1, s.enc2
        return fw.sample(t)[:2]

    def scales(t: float) -> tuple[float, float]:
        if isinstance(fw, CFirmware):
            (info,) = [f for f in frames(t, Hello(PROTOCOL_ZERO, 100_000)) if isinstance(f, Info)]
        else:
            info = fw.hello(t, 0.1)
        return info.counts_per_m1, info.counts_per_m2

    own = scales(0.001)
    if isinstance(fw, CFirmware):
        frames(0.0015, Scales(1e4, 2e4))
    else:
        fw.store_scales(1e4, 2e4)
    assert position(0.002) == (round(AT * 226_000),) * 2 and scales(0.0025) == (1e4, 2e4)
    fw.hang(0.003)
    fw.advance(0.05)
    assert fw.resets == 1 and position(0.06) == (0, 0)
    assert scales(0.07) == own
