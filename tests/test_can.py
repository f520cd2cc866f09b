"""CAN protocol: the DBC codec, and the host driver end to end on python-can's virtual bus and
over slcan on a pseudo-terminal (emulator in a subprocess)."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ecp210.drivers import open_driver
from ecp210.drivers.base import DriverBase, Status
from ecp210.drivers.box.can_emulator import CanEmulator
from ecp210.drivers.box.emulator import Faults
from ecp210.drivers.canmsg import CanCodec, database
from ecp210.drivers.settings import DriverSettings
from ecp210.errors import DriverInitializationError, ProtocolError
from ecp210.rig.config import load_config
from ecp210.rig.session import controller_for
from ecp210.sample import Sample
from ecp210.sim.settings import PlantSettings

pytestmark = pytest.mark.realtime

codec = CanCodec()
OPTS = "watchdog=1&timeout=0.02&max_errors=20"
WD_OPTS = "watchdog=0.2&timeout=0.02&max_errors=20"


def with_opts(url: str, opts: str = OPTS) -> str:
    return url + ("&" if "?" in url else "?") + opts


def test_dbc_has_the_messages_of_the_protocol() -> None:
    names = {m.name for m in database().messages}
    assert names == {"FAULT", "CMD", "POLL", "SAMPLE", "STATUS", "TICK", "TICK_STATUS",
                     "STREAM", "HEARTBEAT", "HELLO", "INFO", "INFO_ENC", "INFO_DAC",
                     "INFO_NAME", "ZERO", "ZEROED", "SCALES"}
    for m in database().messages:
        assert m.length <= 8 and not m.is_extended_frame


@given(st.integers(0, 0xFFFF), st.integers(-0x8000, 0x7FFF), st.booleans())
def test_cmd_round_trip_and_check(seq: int, counts: int, enable: bool) -> None:
    fid, data = codec.cmd(seq, counts, enable)
    name, sig = codec.decode(fid, data)
    assert (name, sig["Seq"], sig["Force"], bool(sig["Enable"])) == ("CMD", seq, counts, enable)
    assert codec.cmd_ok(data)


@given(st.integers(0, 0xFFFF), st.integers(0, 0xFFFF), st.integers(0, 2**32 - 1),
       st.integers(-2**23, 2**23 - 1), st.integers(-2**23, 2**23 - 1), st.integers(0, 0x3F))
def test_sample_pair_round_trip(seq: int, cmd_seq: int, t_us: int, e1: int, e2: int,
                                status: int) -> None:
    (sid, s), (tid, t) = codec.sample(seq, cmd_seq, t_us, e1, e2, status)
    _, ss = codec.decode(sid, s)
    _, ts = codec.decode(tid, t)
    assert (ss["Seq8"], ss["Enc1"], ss["Enc2"], codec.flags(ss)) == (seq & 0xFF, e1, e2, status)
    assert (ts["Seq"], ts["CmdSeq"], ts["RigTime"]) == (seq, cmd_seq, t_us & 0xFFFFFF)
    assert codec.pair_ok(s, t)


def test_check_bytes_catch_corrupted_bytes() -> None:
    _, cmd = codec.cmd(1234, -555, True)
    (_, s), (_, t) = codec.sample(77, 1234, 5_000_000, 12345, -678, 1)
    missed = total = 0
    for pos in range(5):
        for x in range(1, 256):
            bad = bytearray(cmd)
            bad[pos] ^= x
            missed += codec.cmd_ok(bad)
            total += 1
    for pos in range(15):
        for x in range(1, 256):
            pair = bytearray(s + t)
            pair[pos] ^= x
            missed += codec.pair_ok(pair[:8], pair[8:])
            total += 1
    assert missed / total < 0.01


def test_wrong_length_is_a_protocol_error_and_foreign_ids_are_ignored() -> None:
    with pytest.raises(ProtocolError, match="CMD"):
        codec.decode(codec.ids["CMD"], b"\x00\x01")
    assert codec.decode(0x555, b"") is None


def test_info_round_trip() -> None:
    frames = codec.info(1, 226000.0, 1000.5, 0.0006103701889514923, 20.0, 10000, "box-7")
    got = {n: s for n, s in (codec.decode(f, d) for f, d in frames)}
    assert got["INFO"] == {"Version": 1, "Watchdog": 10000}
    assert got["INFO_ENC"]["CountsPerM2"] == 1000.5
    assert got["INFO_DAC"]["NewtonsPerCount"] == pytest.approx(0.00061037, rel=1e-6)
    assert codec.name_of(got["INFO_NAME"]) == "box-7"


@pytest.fixture
def virtual_rig(serve: callable) -> callable:
    """A CAN emulator on python-can's virtual bus, served by a thread."""

    def start(channel: str, **kwargs: object) -> CanEmulator:
        return serve(CanEmulator(PlantSettings(), interface="virtual", channel=channel, **kwargs))

    return start


def paper_law(d: DriverBase) -> callable:
    # the paper's law exactly (geometry "plan"): these tests are about the wire; with the
    # state's geometry a stall that changes the transient can send cart 1 round the gap,
    # which the paper's gains overshoot (docs/report.md, "Regulation from anywhere")
    cfg = load_config("paper").with_overrides(controller={"geometry": "plan"})
    ctl = controller_for(cfg)
    ctl.reset(d.read())
    lim = cfg.safety.force_limit
    return lambda t, s: max(-lim, min(lim, ctl.step(t, s).u))


def test_virtual_bus_closed_loop_converges(virtual_rig: callable, host_loop: callable) -> None:
    em = virtual_rig("cl")
    with open_driver(with_opts(em.url)) as d:
        assert d.info.protocol == 1 and d.info.force_limit == 20.0
        samples = host_loop(d, 3.0, paper_law(d))
    assert abs(samples[-1].x2 - 0.02) < 0.005
    assert em.stats.polls > 0 and em.firmware.trips == 0


def fresh(d: DriverBase) -> Sample:
    """The next sample the rig answered: a read that timed out under load gives the last one
    again, marked STALE (at most ``max_errors`` of them in a row)."""
    while (s := d.read()).status & Status.STALE:
        pass
    return s


def test_virtual_bus_watchdog_trips_and_rearms(virtual_rig: callable, host_loop: callable) -> None:
    em = virtual_rig("wd")
    with open_driver(with_opts(em.url, WD_OPTS)) as d:
        host_loop(d, 0.1, lambda t, s: 1.0)
        time.sleep(0.8)
        s = fresh(d)
        assert s.status & Status.WATCHDOG and em.firmware.force == 0.0, s
        # re-armed, the next command enables it; a host stall longer than the 0.2 s watchdog
        # between the command and the read trips it again, so up to three tries
        for _ in range(3):
            d.rearm()
            d.write(1.0)
            if (s := fresh(d)).status & Status.ENABLED:
                break
        assert s.status & Status.ENABLED, s


def test_virtual_bus_emergency_stop(virtual_rig: callable, estop_check: callable) -> None:
    em = virtual_rig("estop", faults=Faults(estop_at=0.4), trace=[])
    with open_driver(with_opts(em.url)) as d:
        estop_check(d, em, "estop: info 0")


def test_virtual_bus_version_mismatch_rejected(virtual_rig: callable) -> None:
    em = virtual_rig("ver")
    em.versions = (7,)  # a box that speaks only version 7
    with pytest.raises(DriverInitializationError, match="rejected protocol version 1"):
        open_driver(em.url).open()


def test_a_rig_reporting_an_absurd_dac_scale_is_refused_and_gets_0_n(
        virtual_rig: callable) -> None:
    """1e-9 N/count puts the 20 N limit at 2e10 counts, beyond an int16 CMD: one line naming
    the field, and the rig is sent 0 N with the amplifier off."""
    em = virtual_rig("npc")
    em.firmware.newtons_per_count = 1e-9
    with pytest.raises(DriverInitializationError, match="newtons_per_count") as exc:
        open_driver(with_opts(em.url)).open()
    assert "\n" not in str(exc.value)
    deadline = time.monotonic() + 10.0
    while em.stats.commands < 1 and time.monotonic() < deadline:  # the close's command
        time.sleep(0.01)
    assert em.stats.commands == 1 and not em.firmware.enabled and em.firmware.force == 0.0


def test_silent_bus_fails_the_handshake_naming_the_channel() -> None:
    with pytest.raises(DriverInitializationError, match="channel nobody"):
        open_driver("can://virtual/nobody", settings=DriverSettings(open_timeout=0.1)).open()


def test_slcan_corruption_is_counted_not_obeyed(host_loop: callable) -> None:
    trace: list[tuple[float, int]] = []
    em = CanEmulator(PlantSettings(), interface="slcan", watchdog=0.1, trace=trace,
                     faults=Faults(corrupt=0.002, seed=5))
    th = threading.Thread(target=em.serve, daemon=True)
    th.start()
    forces = (1.5, -1.5)
    try:
        with open_driver(with_opts(em.url, "watchdog=1&timeout=0.01&max_errors=50")) as d:
            samples = host_loop(d, 1.5, lambda t, s: forces[int(t * 50) % 2])
            sent = {round(f / d.info.newtons_per_count) for f in forces}
            host_bad = d.stats.crc_errors + d.stats.protocol_errors + d.stats.timeouts
    finally:
        em.stop()
        th.join(5)
    assert host_bad > 0 and em.stats.corrupted > 0
    assert trace and {c for _, c in trace} <= sent
    fresh = [s for s in samples if not s.status & Status.STALE]
    assert fresh and all(abs(s.x1) < 0.1 and abs(s.x2) < 0.1 for s in fresh)


@pytest.mark.slow  # a CAN emulator process over a pty; the virtual bus loop is the fast one
def test_slcan_pty_emulator_subprocess_end_to_end(host_loop: callable) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "ecp210.rig.cli.main", "emulate", "can"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("can://slcan//dev/"), proc.stderr.read()
        with open_driver(with_opts(url)) as d:
            samples = host_loop(d, 3.0, paper_law(d))
        assert abs(samples[-1].x2 - 0.02) < 0.005
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=10)
    assert "watchdog_trips=0" in err


@given(st.integers(0, 0xFFFF), st.integers(0, 2**32 - 1), st.integers(0, 0xFF))
def test_hello_poll_fault_round_trip(a: int, b: int, code: int) -> None:
    for name, values in (("HELLO", {"Version": a, "Watchdog": b}), ("POLL", {"Seq": a}),
                         ("FAULT", {"Code": code, "Info": b})):
        fid, data = codec.encode(name, values)
        assert codec.decode(fid, data) == (name, values)
