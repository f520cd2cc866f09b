"""Driver base, URL registry and the sim:// backend: behaviour seen through the Driver API."""

from __future__ import annotations

import dataclasses
import gc
import math
import struct
import time
from typing import Any

import pytest

from ecp210.drivers import open_driver
from ecp210.drivers.base import Driver, DriverBase, InvalidForceError, RawSample, RigInfo, Status
from ecp210.drivers.settings import DriverSettings
from ecp210.errors import (
    ConfigError,
    DriverConfigError,
    DriverError,
    DriverInitializationError,
    DriverTimeoutError,
)
from ecp210.sim.settings import ActuatorSettings, PlantSettings


@pytest.mark.parametrize("url, fragment", [
    ("ftp://rig", "sim://"),
    ("not a url", "serial://"),
    ("sim://?speed=3", "'speed'"),
    ("sim://host", "no host"),
    ("serial:///dev/ttyUSB0?baud=9600", "baudrate"),  # pyserial's name
    ("serial:///dev/ttyUSB0?timeout=abc", "timeout"),
    ("can://socketcan/can0?bitrate=fast", "bitrate"),
    ("can://socketcan", "can://<interface>/<channel>"),
    ("can://nosuchinterface/x", "nosuchinterface"),
    ("sim://?timeout=0", "read_timeout"),
])
def test_bad_urls_are_rejected_with_the_expected_form(url: str, fragment: str) -> None:
    with pytest.raises(DriverConfigError) as exc:  # a configuration error (exit 2)
        open_driver(url)
    msg = str(exc.value)
    assert fragment in msg and "\n" not in msg
    assert isinstance(exc.value, ConfigError) and isinstance(exc.value, DriverInitializationError)


@pytest.mark.parametrize("url, keyword", [
    ("serial:///dev/ttyUSB0", "plant"),
    ("serial:///dev/ttyUSB0", "lockstep"),
    ("can://virtual/rig", "plant"),
    ("can://virtual/rig", "lockstep"),
    ("sim://", "baud"),
])
def test_backend_options_are_only_for_their_backend(url: str, keyword: str) -> None:
    """Only sim:// takes plant= and lockstep=; any other keyword is named in one line."""
    value = {"plant": PlantSettings(), "lockstep": False, "baud": 9600}[keyword]
    with pytest.raises(DriverConfigError) as exc:
        open_driver(url, **{keyword: value})
    msg = str(exc.value)
    assert f"{keyword}=" in msg and url.split(":")[0] in msg and "\n" not in msg


def test_lockstep_only_for_sim() -> None:
    with pytest.raises(DriverConfigError, match="contradicts"):
        open_driver("sim://?lockstep=0", lockstep=True)
    assert open_driver("sim://", lockstep=False).lockstep is False
    assert open_driver("sim://", plant=PlantSettings(), lockstep=True).lockstep is True
    assert open_driver("sim://").lockstep is True
    assert open_driver("sim://?lockstep=0").lockstep is False
    assert open_driver("serial:///dev/ttyUSB0").lockstep is False


def test_url_options_override_settings() -> None:
    d = open_driver("sim://?timeout=0.5&watchdog=0.2&max_errors=9",
                    settings=DriverSettings(read_timeout=0.01))
    assert (d.settings.read_timeout, d.settings.watchdog, d.settings.max_errors) == (0.5, 0.2, 9)
    assert d.settings.url == "sim://?timeout=0.5&watchdog=0.2&max_errors=9"


def test_sim_is_a_driver_and_reports_info() -> None:
    plant = PlantSettings(actuator=ActuatorSettings(force_limit=7.0))
    with open_driver("sim://", plant=plant) as d:
        # the members of the Driver protocol (a compiled Protocol cannot be runtime-checkable)
        for name in ("url", "lockstep", "info", "rig_fault", "open", "read", "write", "close",
                     "__enter__", "__exit__"):
            assert hasattr(d, name), name
        assert all(callable(getattr(Driver, n)) for n in ("open", "read", "write", "close"))
        info = d.info
        assert info.force_limit == 7.0
        assert info.counts_per_m1 == plant.encoder.counts_per_m1
        assert set(info.to_dict()) >= {"protocol", "counts_per_m1", "counts_per_m2",
                                       "newtons_per_count", "force_limit", "watchdog", "name"}


def test_lockstep_advances_one_period_per_write() -> None:
    period = 2e-3
    with open_driver("sim://", period=period) as d:
        s0 = d.read()
        assert d.read() == s0  # no write, no time passes, same sample
        for k in range(1, 6):
            d.write(0.0)
            s = d.read()
            assert s.seq == s0.seq + k
            assert s.t == pytest.approx(s0.t + k * period)


def test_positive_force_moves_cart1_positive_and_zero_stops_it() -> None:
    with open_driver("sim://") as d:
        x0 = d.read().x1
        for _ in range(300):
            d.write(3.0)
        pushed = d.read()
        assert pushed.x1 > x0 + 1e-3
        assert pushed.status & Status.ENABLED
        for _ in range(2000):
            d.write(0.0)
        a = d.read()
        for _ in range(200):
            d.write(0.0)
        b = d.read()
        assert b.x1 == a.x1  # Coulomb friction holds the cart once the spring lets go


def test_positions_are_quantised_encoder_readings_in_metres() -> None:
    plant = PlantSettings(x1_0=0.0123, x2_0=-0.004)
    with open_driver("sim://", plant=plant) as d:
        s = d.read()
        q1 = 1.0 / d.info.counts_per_m1
        q2 = 1.0 / d.info.counts_per_m2
        assert abs(s.x1 - 0.0123) <= q1 and abs(s.x2 + 0.004) <= q2
        assert s.x1 / q1 == pytest.approx(round(s.x1 / q1))


def test_non_finite_force_writes_zero_and_raises() -> None:
    with open_driver("sim://") as d:
        d.write(2.0)
        for bad in (math.nan, math.inf, -math.inf):
            with pytest.raises(InvalidForceError, match="not finite"):
                d.write(bad)
            assert d.firmware.force == 0.0


def test_force_is_clipped_to_the_rig_limit() -> None:
    plant = PlantSettings(actuator=ActuatorSettings(force_limit=5.0))
    with open_driver("sim://", plant=plant) as d:
        d.write(100.0)
        assert d.firmware.force == pytest.approx(5.0, abs=d.info.newtons_per_count)
        assert d.stats.clipped == 1
        d.write(-100.0)
        assert d.firmware.force == pytest.approx(-5.0, abs=d.info.newtons_per_count)


def test_close_commands_zero_and_is_idempotent() -> None:
    trace: list = []
    d = open_driver("sim://")
    d.open()
    fw = d.firmware
    fw.trace = trace
    d.write(4.0)
    d.close()
    assert fw.force == 0.0 and not fw.enabled
    d.close()
    with pytest.raises(DriverError, match="not open"):
        d.read()
    with pytest.raises(DriverError, match="not open"):
        d.write(1.0)


def test_unclosed_driver_warns() -> None:
    d = open_driver("sim://")
    d.open()
    with pytest.warns(ResourceWarning, match="never closed"):
        del d
        gc.collect()


def test_period_must_be_shorter_than_watchdog() -> None:
    d = open_driver("sim://?watchdog=0.002", period=0.005)
    with pytest.raises(DriverConfigError, match="watchdog"):  # configuration: exit 2
        d.open()
    assert d.firmware is None  # released


# -- what the rig reports ----------------------------------------------------------------------

GOOD_INFO = RigInfo(1, 226_000.0, 226_000.0, 20.0 / 32767, 20.0, 0.010, "box-7")


class InfoRig(DriverBase):
    """A backend whose rig reports ``info``; every command is packed as the wire's int16 (so
    an overflowing count raises as the real backends would) and recorded."""

    def __init__(self, info: RigInfo) -> None:
        super().__init__("fake://rig")
        self.raw = info
        self.sent: list[tuple[int, bool]] = []

    @classmethod
    def from_url(cls, *args: Any, **kwargs: Any) -> DriverBase:
        raise NotImplementedError

    def _open_internal(self) -> RigInfo:
        return self.raw

    def _read_internal(self, timeout: float) -> RawSample:
        return RawSample(1, 0.0, 0, 0, int(Status.ENABLED))

    def _write_internal(self, counts: int, enable: bool) -> None:
        struct.pack("<h", counts)
        self.sent.append((counts, enable))

    def _close_internal(self) -> None:
        pass


@pytest.mark.parametrize("field, value", [
    ("newtons_per_count", math.nan), ("newtons_per_count", math.inf),
    ("newtons_per_count", -20.0 / 32767), ("newtons_per_count", 1e-9),
    ("newtons_per_count", 20.0 / 40_000), ("newtons_per_count", 25.0),
    ("force_limit", math.nan), ("force_limit", -math.inf), ("force_limit", 0.0),
    ("force_limit", -20.0), ("force_limit", 1e6),
    ("counts_per_m1", math.nan), ("counts_per_m1", -226_000.0), ("counts_per_m1", 1e12),
    ("counts_per_m2", math.inf), ("counts_per_m2", 0.5),
    ("watchdog", math.nan), ("watchdog", 0.0), ("watchdog", -0.01), ("watchdog", 1e9),
    ("protocol", -1), ("protocol", 70_000),
    ("name", "bell\x07"), ("name", "bad\ufffdutf8"), ("name", "x" * 40),
])
def test_every_info_value_is_checked_and_the_rig_gets_0_n(field: str, value: object) -> None:
    """NaN, inf, negative, zero where 0 is no fallback, and absurd magnitudes (a force limit
    that does not fit an int16 count) are one line naming the field; the rig is sent 0 N with
    the amplifier off and the driver is closed."""
    d = InfoRig(dataclasses.replace(GOOD_INFO, **{field: value}))
    with pytest.raises(DriverInitializationError) as exc:
        d.open()
    msg = str(exc.value)
    assert field in msg and "\n" not in msg
    assert d.sent == [(0, False)]
    with pytest.raises(DriverError, match="not open"):
        d.write(1.0)


def test_uncalibrated_scales_fall_back_to_the_settings() -> None:
    d = InfoRig(dataclasses.replace(GOOD_INFO, counts_per_m1=0.0, newtons_per_count=0.0))
    with d:
        assert d.info.counts_per_m1 == DriverSettings().counts_per_m1
        assert d.info.newtons_per_count == DriverSettings().newtons_per_count


@pytest.mark.parametrize("counts_at_limit", [32767.4, 32766.6, 1000.0, 1.0])
def test_no_force_overflows_the_int16_command(counts_at_limit: float) -> None:
    """Whatever the force, the command fits the wire: at most the force limit's count,
    never above 32767 (a float32 scale puts the limit a fraction of a count either side)."""
    npc = 20.0 / counts_at_limit
    with InfoRig(dataclasses.replace(GOOD_INFO, newtons_per_count=npc)) as d:
        top = min(32767, math.floor(counts_at_limit))
        for force in (1e300, -1e300, 1.7e308, 1e9, -1e9, 20.0, -20.0, 25.0):
            d.write(force)
            counts = d.sent[-1][0]
            assert abs(counts) == top and math.copysign(1, counts) == math.copysign(1, force)
        d.write(10.0)
        assert d.sent[-1][0] == round(10.0 / npc)
    assert d.stats.clipped >= 5  # the five forces far beyond the limit


def test_realtime_watchdog_trips_latches_and_rearms() -> None:
    with open_driver("sim://?lockstep=0&watchdog=0.02") as d:
        d.write(1.0)
        assert d.read().status & Status.ENABLED
        time.sleep(0.05)  # longer than the watchdog: the host "stalled"
        s = d.read()
        assert s.status & Status.WATCHDOG and not s.status & Status.ENABLED
        assert d.firmware.force == 0.0
        d.write(1.0)  # not obeyed while latched
        assert d.read().status & Status.WATCHDOG and d.firmware.force == 0.0
        d.rearm()
        d.write(1.0)
        s = d.read()
        assert s.status & Status.ENABLED and not s.status & Status.WATCHDOG
        assert d.firmware.force == pytest.approx(1.0, abs=d.info.newtons_per_count)


def test_realtime_sim_follows_the_wall_clock() -> None:
    with open_driver("sim://?lockstep=0&watchdog=1") as d:
        a = d.read()
        time.sleep(0.03)
        b = d.read()
        assert b.seq > a.seq
        assert b.t - a.t >= 0.03  # at least the sleep, however late the reading


class LateRig(InfoRig):
    """A rig whose first ``misses`` reads time out (a host stall delayed its first sample)."""

    def __init__(self, misses: int) -> None:
        super().__init__(GOOD_INFO)
        self.misses = misses

    def _read_internal(self, timeout: float) -> RawSample | None:
        if self.misses:
            self.misses -= 1
            return None
        return super()._read_internal(timeout)


def test_before_the_first_sample_a_miss_reads_again_up_to_max_errors() -> None:
    """With no sample to repeat as STALE, a read that misses reads again: a late first sample
    is the first sample; ``max_errors`` misses in a row still raise, naming the count."""
    with LateRig(misses=DriverSettings().max_errors - 1) as d:
        s = d.read()
        assert s.seq == 1 and not s.status & Status.STALE
        assert d.read().seq == 1 and d.stats.reads == DriverSettings().max_errors + 1
    with LateRig(misses=100) as d, pytest.raises(
            DriverTimeoutError, match=f"no valid sample in {DriverSettings().max_errors} reads"):
        d.read()
