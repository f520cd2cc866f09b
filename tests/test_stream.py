"""Protocol v2, box-timed streaming (``docs/protocol.md`` section 7), from the host's side: the
hardware clock of the executive, the serial driver's ``stream=1`` against the Python box (lost
samples counted) and against a version 1 box (refused), the session's choice of clock, and a
streamed real-time run beside a polled one."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from firmware_build import build
from wire_run import run_through

from ecp210.drivers import open_driver
from ecp210.drivers.base import RawSample, Status
from ecp210.drivers.box.cfirmware import CSerialEmulator
from ecp210.drivers.box.emulator import Faults, SerialEmulator
from ecp210.drivers.protocol import PROTOCOL_VERSION
from ecp210.errors import ConfigError, DriverConfigError, DriverInitializationError
from ecp210.rig.clock import HardwareClock, RealTimeClock
from ecp210.rig.config import load_config
from ecp210.rig.session import build as build_session
from ecp210.sim.settings import PlantSettings

pytestmark = pytest.mark.realtime

PERIOD = 1e-3
MS = 1_000_000  # ns


class Box:
    """Stands in for a streaming driver: samples at rig times ``seq * 1 ms`` reaching the host
    ``delay`` ns after their latch (host clock = rig clock + 5 s), or nothing (None)."""

    def __init__(self, plan: list[tuple[int, int] | None]) -> None:
        self.plan = list(plan)
        self.host_ns = 0
        self.asked: list[bool] = []

    def now(self) -> int:
        return self.host_ns

    def wait_sample(self, timeout: float, newest: bool) -> tuple[RawSample, int] | None:
        self.asked.append(newest)
        step = self.plan.pop(0)
        if step is None:
            self.host_ns += round(timeout * 1e9)
            return None
        seq, delay = step
        arrival = 5_000 * MS + seq * MS + delay
        self.host_ns = max(self.host_ns, arrival)
        return RawSample(seq, seq * PERIOD, 0, 0, 1), arrival


def clock_on(box: Box, **kwargs: Any) -> HardwareClock:
    return HardwareClock(PERIOD, box.wait_sample, now=box.now, **kwargs)


def test_ticks_follow_the_box_count_and_a_lost_sample_is_a_missed_tick() -> None:
    box = Box([(40, 300_000), (41, 300_000), (43, 800_000), (44, 300_000)])
    clock = clock_on(box)
    got = [(clock.wait_next(), clock.k, clock.missed, clock.late_ns, clock.rig_t)
           for _ in range(4)]
    assert [g[1] for g in got] == [0, 1, 3, 4]  # sample 42 never came
    assert [g[0] for g in got] == pytest.approx([0.0, PERIOD, 3 * PERIOD, 4 * PERIOD])
    assert [g[2] for g in got] == [0, 0, 1, 0] and clock.missed_total == 1
    # the constant 0.3 ms of the link is not lateness; sample 43's extra 0.5 ms is
    assert [g[3] for g in got] == [0, 0, 500_000, 0]
    assert [g[4] for g in got] == pytest.approx([0.040, 0.041, 0.043, 0.044])
    assert box.asked == [True] * 4  # skip: the newest queued sample


def test_lateness_is_measured_against_the_promptest_sample() -> None:
    box = Box([(0, 900_000), (1, 200_000), (2, 200_000)])
    clock = clock_on(box)
    lates = []
    for _ in range(3):
        clock.wait_next()
        lates.append(clock.late_ns)
    assert lates == [0, 0, 0]  # the first looked prompt until a faster one came...
    box.plan.append((3, 1_200_000))
    clock.wait_next()
    assert clock.late_ns == 1_000_000  # ...then lateness counts from 0.2 ms


def test_no_sample_within_the_timeout_runs_a_tick_where_the_host_clock_says_it_is() -> None:
    box = Box([(0, 100_000), None, None, (9, 100_000)])
    clock = clock_on(box, timeout=4e-3)
    clock.wait_next()
    clock.wait_next()
    # a tick on sample 0, 4 ms after it came: grid point 4, samples 1-3 missed
    assert (clock.k, clock.missed, clock.behind) == (4, 3, 4)
    clock.wait_next()
    assert (clock.k, clock.missed, clock.behind) == (8, 3, 8)
    clock.wait_next()
    assert (clock.k, clock.missed, clock.missed_total) == (9, 0, 6)  # 1-3 and 5-7 missed


def test_a_sample_that_comes_after_its_tick_ran_without_it_is_dropped() -> None:
    box = Box([(0, 100_000), None, (3, 4_000_000), (5, 100_000)])
    clock = clock_on(box, timeout=4e-3)
    clock.wait_next()
    clock.wait_next()
    assert clock.k == 4
    clock.wait_next()  # sample 3 (for grid point 3, passed) is dropped, sample 5 runs
    assert (clock.k, clock.too_late, clock.missed, clock.rig_t) == (5, 1, 0, 0.005)


def test_catch_up_takes_the_oldest_sample_and_reports_the_backlog() -> None:
    box = Box([(0, 100_000), (1, 3_100_000)])
    clock = clock_on(box, overrun="catch-up")
    clock.wait_next()
    clock.wait_next()
    assert box.asked == [False, False] and clock.behind == 3


def test_a_wait_that_starts_after_the_next_sample_was_due_is_an_overrun() -> None:
    box = Box([(0, 100_000), (1, 100_000), (2, 100_000)])
    clock = clock_on(box)
    clock.wait_next()
    clock.wait_next()
    assert clock.overruns == 0
    box.host_ns += round(2.5 * MS)  # tick 1 took 2.5 ms: sample 2 was due 1.5 ms ago
    clock.wait_next()
    assert clock.overruns == 1 and clock.overrun_ns == pytest.approx(1.5 * MS, abs=1)


def test_a_bad_overrun_policy_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="overrun"):
        HardwareClock(PERIOD, Box([]).wait_sample, overrun="wait")


# -- the serial driver with stream=1 --------------------------------------------------------


@pytest.mark.parametrize("box", ["python", "c"])
def test_lost_ticks_are_counted_as_gaps_in_the_box_count(serve: Callable, box: str) -> None:
    if box == "c":
        build("host")
    kind = CSerialEmulator if box == "c" else SerialEmulator
    em = serve(kind(PlantSettings(), faults=Faults(drop=0.05, seed=3)))
    drv = open_driver(em.url + "?stream=1&watchdog=1&max_errors=50", period=PERIOD)
    seqs = []
    with drv:
        assert drv.info.protocol == 2 and "hardware" in drv.clocks
        for _ in range(400):
            s = drv.read(0.05)
            if not s.status & Status.STALE:
                if not seqs:  # TICKs queued since the handshake and skipped for this one
                    before = drv.stats.lost
                seqs.append(s.seq)
            drv.write(0.0)
        lost = drv.stats.lost - before
    steps = np.diff(seqs)
    assert np.all(steps >= 1)
    assert lost == int((steps - 1).sum()) > 0
    assert before == seqs[0]  # the box counts from 0: those before the first read are lost too


def test_stream_1_is_refused_by_a_version_1_box_with_a_hint_to_poll(serve: Callable) -> None:
    v1 = SerialEmulator(PlantSettings())
    v1.versions = (PROTOCOL_VERSION,)  # a box that knows no STREAM
    em = serve(v1)
    drv = open_driver(em.url + "?stream=1", period=PERIOD)
    with pytest.raises(DriverInitializationError, match="stream=0"):
        drv.open()
    with open_driver(em.url, period=PERIOD) as polled:  # the default polls: v1
        assert polled.info.protocol == 1 and polled.clocks == ("realtime",)


@pytest.mark.parametrize("query,period,why", [("stream=maybe", PERIOD, "0/1"),
                                              ("stream=1", 1 / 3000, "whole number of µs"),
                                              ("stream=1", 2.0, "1000000")])
def test_bad_stream_options_are_configuration_errors(query: str, period: float,
                                                     why: str) -> None:
    with pytest.raises(DriverConfigError, match=why):
        open_driver(f"serial:///dev/null?{query}", period=period)


# -- the session picks the clock --------------------------------------------------------------


@pytest.mark.parametrize("query,clock,kind", [("?stream=1", "auto", HardwareClock),
                                              ("?stream=1", "hardware", HardwareClock),
                                              ("?stream=1", "realtime", RealTimeClock),
                                              ("", "auto", RealTimeClock)])
def test_the_session_runs_the_hardware_clock_when_the_driver_offers_it(
        serve: Callable, query: str, clock: str, kind: type) -> None:
    em = serve(SerialEmulator(PlantSettings()))
    cfg = load_config("paper").with_overrides(driver={"url": em.url + query},
                                              loop={"clock": clock})
    with build_session(cfg, telemetry=None) as session:
        assert type(session.clock) is kind
        assert session.meta["clock"] == kind.name


def test_the_run_summary_names_the_clock_that_ran(serve: Callable) -> None:
    em = serve(SerialEmulator(PlantSettings()))
    cfg = load_config("paper").with_overrides(
        driver={"url": em.url + "?stream=1&watchdog=1&max_errors=50"},
        loop={"duration": 0.2, "max_missed": 1000}, safety={"stale_ticks": 1000})
    with build_session(cfg, telemetry=None) as session:
        res = session.run(handle_signals=False)
    line = next(ln for ln in res.summary() if " ticks in " in ln)
    assert res.exit_code == 0 and "(hardware clock, " in line and "(real time, " not in line


def test_a_hardware_clock_the_driver_cannot_pace_is_a_config_error(serve: Callable) -> None:
    em = serve(SerialEmulator(PlantSettings()))
    cfg = load_config("paper").with_overrides(driver={"url": em.url}, loop={"clock": "hardware"})
    with pytest.raises(ConfigError, match="stream=1"):
        build_session(cfg, telemetry=None)


# -- a streamed run beside a polled one -----------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("box", ["python", "c"])
def test_a_streamed_run_logs_the_box_clock_one_period_apart_and_reaches_the_setpoint(
        tmp_path: Path, box: str) -> None:
    """Against the Python box and the C firmware's host build (``--firmware c``)."""
    if box == "c":
        build("host")
    x2d = load_config("paper").controller.x2d
    polled_run = run_through(tmp_path, "serial", box)
    streamed_run = run_through(tmp_path, "serial", box, "&stream=1")
    polled, polled_err = polled_run.log, polled_run.output
    streamed, err = streamed_run.log, streamed_run.output
    assert "hardware clock" in err.splitlines()[0] and "real time" in polled_err.splitlines()[0]
    assert "(hardware clock," in err and "(real time," in polled_err  # the end summary too
    t = streamed.ticks
    # How many ticks each path holds depends on this machine's stalls (after a stall the box's
    # queued samples arrive in a burst and the skip policy runs the newest: under injected
    # stalls the streamed run held fewer ticks than the polled one): that comparison is a
    # benchmark (tools/bench_drivers.py). What must hold here: both ran, every tick the
    # streamed run missed is counted, and the box's clock is exact.
    assert len(polled.ticks["seq"]) > 0 and len(t["seq"]) > 0
    x2 = t["x2"]
    # within 10 % of x2d: on a loaded 2-core VM a streamed run missed 353 of 4000 ticks (the
    # force held over each gap) and stuck 1.8 mm past x2d; a dead stream stays near 0 m
    assert abs(x2[-1] - x2d) < 0.1 * x2d and max(x2) < 1.2 * x2d
    seq, rig_t = t["seq"], t["rig_t"]
    steps = np.diff(seq)
    # the box's latch instants: exactly one period per step of its count, gaps included; a
    # tick that found no sample within the timeout ran on the previous one (same rig_t)
    fresh = np.concatenate(([True], np.diff(rig_t) != 0))
    assert np.array_equal(np.round((rig_t[fresh] - rig_t[0]) * 1e6),
                          np.round((seq[fresh] - seq[0]) * 1e3))
    assert fresh.mean() > 0.9
    missed = int((steps - 1).sum())
    assert f"missed ticks {missed}," in err  # counted, not hidden
    noted = sum(int(e.text.split(" samples")[0].split(": ")[1]) for e in streamed.events
                if e.kind == "missed")
    assert noted <= missed
    assert np.all(np.diff(t["host_us"]) > 0)
