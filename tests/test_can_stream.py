"""Protocol v2 on the CAN wire (``docs/protocol.md`` section 7, issue 14): the stream of the
Python box, of the C firmware's host build and of the STM32F4 build under QEMU (its CAN wire
as slcan on a second pty: ``tests/qemu_box.py``) spoken to in raw frames, the host driver's
``stream=1`` (negotiation, lost samples counted, a version 1 box refused), the session's
hardware clock, and streamed closed-loop runs (in-process on python-can's virtual bus; over
slcan on a pty beside a polled run, with either emulated box)."""

from __future__ import annotations

import binascii
import itertools
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from firmware_build import build
from qemu_box import qemu_can_box
from wire_run import run_through

import ecp210
from ecp210.drivers import open_driver
from ecp210.drivers.base import Status
from ecp210.drivers.box.can_emulator import CanEmulator
from ecp210.drivers.box.cfirmware import CCanEmulator, CFirmware
from ecp210.drivers.box.emulator import Faults
from ecp210.drivers.canmsg import CanCodec
from ecp210.errors import DriverInitializationError
from ecp210.rig.clock import HardwareClock
from ecp210.rig.config import load_config
from ecp210.rig.session import build as build_session
from ecp210.sim.settings import PlantSettings

pytestmark = pytest.mark.realtime

PERIOD = 1e-3
codec = CanCodec()
ID_NAMES = {v: k for k, v in codec.ids.items()}


class RawHost:
    """A host speaking CAN frames to a box directly (no driver), as the conformance suite
    speaks serial frames."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self._tick: tuple[dict[str, Any], bytes] | None = None

    def send(self, name: str, values: dict[str, Any]) -> None:
        fid, data = codec.cmd(values["Seq"], values["Force"], values["Enable"]) \
            if name == "CMD" else codec.encode(name, values)
        self.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))

    def frames(self, duration: float) -> Iterator[tuple[str, dict[str, Any], bytes]]:
        """The box's frames for ``duration`` s (heartbeats left out)."""
        end = time.monotonic() + duration
        while (left := end - time.monotonic()) > 0:
            msg = self.bus.recv(left)
            if msg is None:
                return
            name = ID_NAMES.get(msg.arbitration_id)
            if name and name != "HEARTBEAT":
                data = bytes(msg.data)
                yield name, codec.decode(msg.arbitration_id, data)[1], data

    def ticks(self, duration: float) -> list[dict[str, Any]]:
        """TICK_STATUS signals (plus the TICK's flags), pair checked, for ``duration`` s (a
        pair split by the end of the last call is completed in this one)."""
        out = []
        for name, sig, data in self.frames(duration):
            if name == "TICK":
                self._tick = (sig, data)
            elif name == "TICK_STATUS":
                tick, self._tick = self._tick, None
                assert tick is not None and codec.pair_ok(tick[1], data)
                assert tick[0]["Seq8"] == sig["Seq"] & 0xFF
                out.append({**sig, "status": codec.flags(tick[0])})
        return out

    def first_ticks(self, within: float = 2.0) -> list[dict[str, Any]]:
        """The ticks of the first 50 ms window that has any, waiting up to ``within`` s (a
        stalled host or box may send none in a given 0.1 s)."""
        end = time.monotonic() + within
        while not (got := self.ticks(0.05)) and time.monotonic() < end:
            pass
        return got

    def poll(self, seq: int) -> tuple[dict[str, Any], dict[str, Any]]:
        """POLL ``seq``: the SAMPLE and the STATUS answering it."""
        self.send("POLL", {"Seq": seq})
        sample: dict[str, Any] | None = None
        for name, sig, _ in self.frames(2.0):
            if name == "SAMPLE":
                sample = sig
            elif name == "STATUS" and sig["Seq"] == seq and sample is not None:
                return sample, sig
        pytest.fail(f"no SAMPLE + STATUS answering POLL {seq}")

    def hello(self, version: int) -> dict[str, dict[str, Any]]:
        self.send("HELLO", {"Version": version, "Watchdog": 300_000})
        got: dict[str, dict[str, Any]] = {}
        for name, sig, _ in self.frames(2.0):
            got[name] = sig
            if name == "INFO_NAME":
                break
        return got


@pytest.fixture(params=["python", "c", pytest.param("qemu", marks=pytest.mark.slow)])
def raw(request: pytest.FixtureRequest, serve: Callable
        ) -> Iterator[tuple[CanEmulator | None, RawHost]]:
    """The Python box or the C firmware's host build on python-can's virtual bus, or the
    STM32F4 build under QEMU over slcan (no emulator: None; a fresh box per case, as the
    others; a HELLO at the end stops its stream before the adapter is closed)."""
    if request.param == "qemu":
        with qemu_can_box() as bus:
            host = RawHost(bus)
            yield None, host
            host.hello(1)
        return
    if request.param == "c":
        build("host")
    kind = CCanEmulator if request.param == "c" else CanEmulator
    em = serve(kind(PlantSettings(), interface="virtual", channel=f"raw2{request.param}"))
    host = RawHost(can.Bus(interface="virtual", channel=f"raw2{request.param}"))
    yield em, host
    host.bus.shutdown()


def force(em: CanEmulator) -> float:
    """The force the box applies (N)."""
    fw = em.firmware
    return fw.box.dac * fw.newtons_per_count if isinstance(fw, CFirmware) else fw.force


def check_force(em: CanEmulator | None, counts: int) -> None:
    """The box applies ``counts`` DAC counts, where its DAC can be read: the emulators' (QEMU's
    is a variable no frame reports; its frames' Enabled flag and CmdSeq are checked instead)."""
    if em is not None:
        assert force(em) == pytest.approx(counts * em.firmware.newtons_per_count)


def test_the_box_streams_on_its_timer_exactly_one_period_apart(raw: tuple) -> None:
    em, host = raw
    assert host.hello(2)["INFO"]["Version"] == 2
    host.send("STREAM", {"Period": 2000})
    ticks = host.ticks(0.5)
    assert len(ticks) > 20
    seq = [t["Seq"] for t in ticks]
    assert seq == list(range(seq[0], seq[0] + len(seq))) and seq[0] == 0  # none skipped
    assert all((b["RigTime"] - a["RigTime"]) % 2**24 == 2000
               for a, b in itertools.pairwise(ticks))  # latch instants, not send times
    # a CMD answering TICK n: a later TICK carries CmdSeq n, and the box obeys it
    n = ticks[-1]["Seq"]
    host.send("CMD", {"Seq": n, "Force": 625, "Enable": 1})
    later = host.ticks(0.1)
    assert later and later[-1]["CmdSeq"] == n and later[-1]["status"] & Status.ENABLED
    check_force(em, 625)
    # a CMD answering an old TICK is obeyed when it comes: held until then (zero-order hold)
    host.send("CMD", {"Seq": later[0]["Seq"], "Force": 0, "Enable": 0})
    last = host.ticks(0.1)[-1]
    assert last["CmdSeq"] == later[0]["Seq"] and not last["status"] & Status.ENABLED
    check_force(em, 0)
    host.send("STREAM", {"Period": 0})
    host.ticks(0.1)  # what was in flight
    assert host.ticks(0.2) == []


def test_a_cmd_with_reserved_flag_bits_is_ignored_as_on_serial(raw: tuple) -> None:
    """docs/protocol.md section 4 (issue 25 item 9): bits 33-39 of CMD are reserved; a CMD
    setting one, with a valid check byte, is invalid: not obeyed, no watchdog feed, no
    CmdSeq. On all three boxes: the STM32F4 build under QEMU runs the core's CAN code on the
    ARM through its slcan wire (QEMU models no CAN controller)."""
    em, host = raw
    host.hello(1)
    fid, data = codec.cmd(7, 625, True)
    flags = bytes((data[4] | 0x02,))
    bad = data[:4] + flags + bytes((binascii.crc_hqx(data[:4] + flags, 0xFFFF) & 0xFF,))
    host.bus.send(can.Message(arbitration_id=fid, data=bad, is_extended_id=False))
    sample, status = host.poll(1)
    assert status["CmdSeq"] == 0 and not codec.flags(sample) & Status.ENABLED
    check_force(em, 0)
    host.send("CMD", {"Seq": 8, "Force": 625, "Enable": 1})  # the same CMD, flags clean
    sample, status = host.poll(2)
    assert status["CmdSeq"] == 8 and codec.flags(sample) & Status.ENABLED
    check_force(em, 625)
    host.send("CMD", {"Seq": 9, "Force": 0, "Enable": 0})


def test_a_hello_stops_the_stream_and_a_v1_session_ignores_stream(raw: tuple) -> None:
    _, host = raw
    host.hello(2)
    host.send("STREAM", {"Period": 1000})
    assert host.first_ticks()
    assert host.hello(1)["INFO"]["Version"] == 1
    host.ticks(0.05)
    after = host.ticks(0.2)
    assert after == [], f"ticks after the HELLO's INFO: {[t['Seq'] for t in after]}"
    host.send("STREAM", {"Period": 1000})  # a version 1 session: ignored
    after = host.ticks(0.2)
    assert after == [], f"ticks in a version 1 session: {[t['Seq'] for t in after]}"


def test_a_bad_period_is_a_fault_and_the_stream_goes_on_as_it_was(raw: tuple) -> None:
    _, host = raw
    host.hello(2)
    host.send("STREAM", {"Period": 1000})
    host.send("STREAM", {"Period": 50})
    names, faults = [], []
    for name, sig, _ in host.frames(0.3):
        names.append(name)
        if name == "FAULT":
            faults.append(sig)
    assert faults == [{"Code": 255, "Info": 50}]
    after = names[names.index("FAULT"):]
    assert after.count("TICK_STATUS") > 10  # still streaming at 1 ms


def test_ticks_do_not_feed_the_watchdog(raw: tuple) -> None:
    em, host = raw
    host.hello(2)
    host.send("CMD", {"Seq": 0, "Force": 100, "Enable": 1})  # before the first latch
    host.send("STREAM", {"Period": 1000})
    ticks = host.ticks(0.6)  # watchdog 0.3 s
    assert ticks[0]["status"] & Status.ENABLED and ticks[-1]["status"] & Status.WATCHDOG
    assert not ticks[-1]["status"] & Status.ENABLED
    check_force(em, 0)
    if em is not None:
        assert em.firmware.trips == 1


# -- the host driver with stream=1 -----------------------------------------------------------


def test_lost_ticks_are_counted_as_gaps_in_the_box_count(serve: Callable) -> None:
    em = serve(CanEmulator(PlantSettings(), interface="virtual", channel="lost",
                           faults=Faults(drop=0.05, seed=3)))
    drv = open_driver(em.url + "?stream=1&watchdog=1&max_errors=50", period=PERIOD)
    seqs = []
    with drv:
        assert drv.info.protocol == 2 and drv.clocks == ("hardware", "realtime")
        for _ in range(400):
            s = drv.read(0.05)
            if not s.status & Status.STALE:
                seqs.append(s.seq)
            drv.write(0.0)
        lost = drv.stats.lost
    steps = np.diff(seqs)
    assert np.all(steps >= 1)
    # every sample the box counted up to the last one read was read or counted lost, once
    assert lost == seqs[-1] + 1 - len(seqs) >= int((steps - 1).sum()) > 0
    assert drv.stats.crc_errors > 0  # a pair with one half dropped is not a sample


def test_stream_1_is_refused_by_a_version_1_box_with_a_hint_to_poll(serve: Callable) -> None:
    em = serve(CanEmulator(PlantSettings(), interface="virtual", channel="v1box"))
    em.versions = (1,)
    with pytest.raises(DriverInitializationError, match="stream=0"):
        open_driver(em.url + "?stream=1", period=PERIOD).open()
    with open_driver(em.url + "?watchdog=1", period=PERIOD) as polled:
        assert polled.info.protocol == 1 and polled.clocks == ("realtime",)
    assert em.stats.ticks == 0


def test_close_stops_the_stream(serve: Callable) -> None:
    em = serve(CanEmulator(PlantSettings(), interface="virtual", channel="stop"))
    with open_driver(em.url + "?stream=1&watchdog=1", period=PERIOD) as d:
        d.read(0.5)
    time.sleep(0.1)
    n = em.stats.ticks
    time.sleep(0.2)
    assert n > 0 and em.stats.ticks == n and em.stream_us == 0 and not em.firmware.enabled


def test_the_session_runs_the_hardware_clock_for_a_streaming_can_box(serve: Callable) -> None:
    em = serve(CanEmulator(PlantSettings(), interface="virtual", channel="clk"))
    cfg = load_config("paper").with_overrides(driver={"url": em.url + "?stream=1&watchdog=1"})
    with build_session(cfg, telemetry=None) as session:
        assert type(session.clock) is HardwareClock and session.meta["clock"] == "hardware"


# -- streamed runs ---------------------------------------------------------------------------


def patient(url: str) -> Any:
    """The paper config on ``url``, patient with this VM: the box and the stream are under test,
    not the host's stalls (a full CI run at load 8 once held this process 1.1 s)."""
    return load_config("paper").with_overrides(
        driver={"url": url}, loop={"max_missed": 5000}, safety={"stale_ticks": 1000})


def check_streamed_log(log: Any, missed: int) -> None:
    """Reaches the setpoint; the box's clock steps one period per step of its count (gaps
    included); the missed ticks are the gaps, counted."""
    x2d = load_config("paper").controller.x2d
    t = log.ticks
    x2 = t["x2"]
    # within 10 % of x2d: on a loaded 2-core VM a streamed run missed 353 of 4000 ticks (the
    # force held over each gap) and stuck 1.8 mm past x2d; a dead stream stays near 0 m
    assert abs(x2[-1] - x2d) < 0.1 * x2d and max(x2) < 1.2 * x2d
    seq, rig_t = t["seq"], t["rig_t"]
    fresh = np.concatenate(([True], np.diff(rig_t) != 0))  # the rest ran on the last sample
    assert np.array_equal(np.round((rig_t[fresh] - rig_t[0]) * 1e6),
                          np.round((seq[fresh] - seq[0]) * 1e3))
    assert fresh.mean() > 0.9
    assert missed == int((np.diff(seq) - 1).sum())
    assert np.all(np.diff(t["host_us"]) > 0)


@pytest.mark.slow  # 4 s of streamed real time (issue 23 item 11 saw it fail at load 4.8)
def test_a_streamed_run_on_the_virtual_bus(serve: Callable, tmp_path: Path) -> None:
    em = serve(CanEmulator(PlantSettings(), interface="virtual", channel="run2"))
    out = tmp_path / "can_stream.mcap"
    cfg = patient(f"{em.url}?stream=1&watchdog=1&timeout=0.02&max_errors=20")
    result = ecp210.run(cfg, duration=3.0, out=out, handle_signals=False)
    assert result.exit_code == 0, result.message
    check_streamed_log(ecp210.read_log(out), result.missed)
    assert em.stats.ticks > 0 and em.firmware.trips == 0


@pytest.mark.slow
@pytest.mark.parametrize("box", ["python", "c"])
def test_a_streamed_slcan_run_beside_a_polled_one(tmp_path: Path, box: str) -> None:
    if box == "c":
        build("host")
    polled_run = run_through(tmp_path, "can", box)
    streamed_run = run_through(tmp_path, "can", box, "&stream=1")
    polled, polled_err = polled_run.log, polled_run.output
    streamed, err = streamed_run.log, streamed_run.output
    assert "hardware clock" in err.splitlines()[0] and "real time" in polled_err.splitlines()[0]
    assert len(polled.ticks["seq"]) > 0
    missed = int(err.split("missed ticks ")[1].split(",")[0])
    check_streamed_log(streamed, missed)


@pytest.mark.parametrize("kind", [CanEmulator, CCanEmulator], ids=["python", "c"])
def test_a_frame_read_after_a_stall_comes_after_every_tick_owed_and_is_answered(
        kind: type[CanEmulator]) -> None:
    """The emulator's process stalled 200 ms mid-stream (no thread here: its steps by hand),
    then reads a HELLO: the 200 TICK pairs owed before it go out first, then its INFO (the C
    box's 64-frame CAN queue had overflowed in one catch-up, and the INFO was lost)."""
    if kind is CCanEmulator:
        build("host")
    channel = f"stall{kind.__name__}"
    em = kind(PlantSettings(), interface="virtual", channel=channel)
    host = RawHost(can.Bus(interface="virtual", channel=channel))
    try:
        for name, values, t in (("HELLO", {"Version": 2, "Watchdog": 1_000_000}, 0.0),
                                ("STREAM", {"Period": 1000}, 0.0),
                                ("HELLO", {"Version": 1, "Watchdog": 1_000_000}, 0.2)):
            em.handle(*codec.encode(name, values), t)
        em.release(math.inf)  # replies are stamped on the wall clock, the handling by hand
        names = [name for name, _, _ in host.frames(0.5)]
        info = names[:4]  # INFO, INFO_ENC, INFO_DAC, INFO_NAME: the first HELLO's answer
        assert info[0] == "INFO" and names[-4:] == info and len(names) == 408
        assert names[4:-4] == ["TICK", "TICK_STATUS"] * 200
    finally:
        host.bus.shutdown()
        em.close()
