"""Unit tests of the C core (``firmware/core``) through its host port: encoder extension over
16-bit counter wrap, the µs clock wrap, a held E-stop, clipping, the CAN link, the stream timer
of version 2 (late service passes, the clock wrap, CAN HELLOs), the ZERO of version 3 (both
encoders together, across the counters' wrap, ZEROED on either wire)."""

from __future__ import annotations

import subprocess
import sys

import pytest
from firmware_build import build

from ecp210.drivers.base import Status
from ecp210.drivers.box.cbox import WIRE_CAN, WIRE_SERIAL, CBox
from ecp210.drivers.canmsg import CanCodec, default_base_id
from ecp210.drivers.protocol import (
    DELIMITER,
    Cmd,
    Deframer,
    Fault,
    Hello,
    Poll,
    SampleFrame,
    Stream,
    Tick,
    Zero,
    Zeroed,
    decode,
    encode,
)
from ecp210.errors import ConfigError

CPM = 226_637.0
NPC = 20.0 / 32767


@pytest.fixture(scope="module", autouse=True)
def host_library() -> None:
    build("host")


def make_box(bits: int = 16, now_us: int = 0, wires: int = 1,
             can_base: int | None = None) -> CBox:
    return CBox(counts_per_m1=CPM, counts_per_m2=CPM, newtons_per_count=NPC, force_limit=20.0,
                max_counts=32767, watchdog_us=10_000, name="unit", enc_bits=bits,
                wires=wires, now_us=now_us, can_base=can_base)


def frames(box: CBox) -> list[object]:
    return [decode(c) for c in Deframer().feed(box.sent())]


def send(box: CBox, frame: object) -> list[object]:
    box.serial(DELIMITER + encode(frame))  # type: ignore[arg-type]
    return frames(box)


def sample(box: CBox, seq: int = 1) -> SampleFrame:
    (s,) = send(box, Poll(seq))
    assert isinstance(s, SampleFrame)
    return s


@pytest.mark.parametrize("bits", [16, 32])
def test_positions_count_both_ways_across_counter_wrap_with_sign(bits: int) -> None:
    box = make_box(bits)
    path = [*range(0, 300_001, 29_000), *range(300_000, -300_001, -31_000),
            *range(-300_000, 1, 25_000)]
    for i, pos in enumerate(path):  # each step less than half a 16-bit counter
        box.inputs(i * 100, pos, -pos)
        box.service()
        s = sample(box, i)
        assert (s.enc1, s.enc2) == (pos, -pos)


def test_a_counter_read_at_every_step_follows_any_distance() -> None:
    box = make_box(16)
    pos = 0
    for i in range(200):  # 200 steps of 32,000 counts: the 16-bit counter wraps ~100 times
        pos += 32_000
        box.inputs(i, pos, 0)
        box.service()
    assert sample(box).enc1 == pos == 6_400_000


def test_the_watchdog_and_rig_time_work_across_the_32_bit_clock_wrap() -> None:
    start = 2**32 - 4_000
    box = make_box(now_us=start)
    box.inputs(start, 0, 0)
    send(box, Hello(1, 10_001))
    send(box, Cmd(1, 100, True))
    box.inputs(start + 9_000, 0, 0)  # past the wrap, within the watchdog
    s = sample(box)
    assert s.t_us == 5_000 and s.status & Status.ENABLED and box.dac == 100
    box.inputs(start + 10_002, 0, 0)
    box.service()
    assert box.dac == 0 and sample(box).status & Status.WATCHDOG


def test_a_held_estop_keeps_the_latch_until_released() -> None:
    box = make_box()
    send(box, Hello(1, 100_000))
    send(box, Cmd(1, 500, True))
    box.inputs(10, 0, 0, estop=True)
    box.service()
    (fault,) = frames(box)
    assert fault == Fault(2, "emergency stop pressed") and box.dac == 0
    send(box, Cmd(2, 0, False))  # re-arm refused while the loop is open
    assert sample(box).status & (Status.FAULT | Status.ESTOP) == Status.FAULT | Status.ESTOP
    box.service()
    assert frames(box) == []  # one FAULT frame per press
    box.inputs(20, 0, 0)
    send(box, Cmd(3, 0, False))
    send(box, Cmd(4, 500, True))
    assert sample(box).status & (Status.ENABLED | Status.FAULT) == Status.ENABLED
    assert box.dac == 500


def test_a_limit_input_trips_to_0_n_and_stays_latched_while_active() -> None:
    """docs/protocol.md section 2, rule 6: FAULT(4) once, 0 N, FAULT | LIMIT latched like the
    E-stop; a re-arm while the switch is still active is refused."""
    box = make_box()
    send(box, Hello(1, 100_000))
    send(box, Cmd(1, 500, True))
    assert box.dac == 500 and box.amp_enabled
    box.inputs(10, 0, 0, limit=True)
    box.service()
    (fault,) = frames(box)
    assert fault == Fault(4, "limit switch active")
    assert box.dac == 0 and not box.amp_enabled
    send(box, Cmd(2, 500, True))  # latched: not obeyed
    assert box.dac == 0
    send(box, Cmd(3, 0, False))  # still active: the latch stays, no second FAULT
    status = sample(box).status
    assert status & (Status.FAULT | Status.LIMIT | Status.ENABLED) == Status.FAULT | Status.LIMIT
    box.inputs(20, 0, 0)
    box.service()
    assert frames(box) == [] and sample(box).status & Status.FAULT  # released: still latched
    send(box, Cmd(4, 0, False))
    send(box, Cmd(5, 500, True))
    assert sample(box).status & (Status.ENABLED | Status.FAULT | Status.LIMIT) == Status.ENABLED
    assert box.dac == 500


def test_the_hardware_watchdog_resets_a_stopped_main_loop_to_0_n_and_says_so() -> None:
    """docs/protocol.md section 2, rule 7: the host port's modelled hardware watchdog
    (HAL_WATCHDOG_US = 5 ms) fires once the main loop has not completed a pass for longer."""
    box = make_box()
    send(box, Hello(1, 1_000_000))
    send(box, Cmd(1, 500, True))
    assert box.dac == 500 and box.amp_enabled
    for t in range(0, 5_001, 100):  # the main loop stopped at 0: only the hardware runs
        box.inputs(t, 0, 0)
        assert not box.hardware()
    assert box.dac == 500  # the core's own watchdog (1 s) is not the one that acts
    box.inputs(5_001, 0, 0)
    assert box.hardware() and box.watchdog_resets == 1
    assert box.dac == 0 and not box.amp_enabled
    assert frames(box) == [Fault(255, "watchdog reset")]
    state = box.state()
    assert not state.session and not state.enabled and state.stream_us == 0
    send(box, Cmd(2, 500, True))  # no session after the reset: ignored
    assert box.dac == 0
    for t in range(5_001, 20_000, 100):  # a running main loop keeps it quiet
        box.inputs(t, 0, 0)
        box.service()
        assert not box.hardware()


def test_commands_are_clipped_to_the_box_limit_and_flagged() -> None:
    box = CBox(counts_per_m1=CPM, counts_per_m2=CPM, newtons_per_count=1.6e-3,
               force_limit=5.0, max_counts=3125, watchdog_us=10_000, name="clip")
    send(box, Hello(1, 0))
    send(box, Cmd(1, -4000, True))
    assert box.dac == -3125 and sample(box).status & Status.SATURATED
    send(box, Cmd(2, 3125, True))
    assert box.dac == 3125 and not sample(box).status & Status.SATURATED


def test_the_can_link_answers_in_the_dbc_layout() -> None:
    codec = CanCodec()
    box = make_box(wires=WIRE_CAN)
    box.inputs(1234, -7_000, 5, limit=True)
    box.service()
    box.can(*codec.encode("HELLO", {"Version": 1, "Watchdog": 50_000}))
    info = {name: sig for name, sig in (codec.decode(i, d) for i, d in box.sent_can())}
    assert info["INFO"] == {"Version": 1, "Watchdog": 50_000}
    assert info["INFO_ENC"]["CountsPerM1"] == CPM
    assert codec.name_of(info["INFO_NAME"]) == "unit"
    fid, data = codec.cmd(7, 300, True)
    box.can(fid, data[:5] + bytes(((data[5] + 1) & 0xFF,)))  # bad check byte: ignored
    box.can(*codec.encode("POLL", {"Seq": 0x1234}))
    (s_id, s), (st_id, st) = box.sent_can()
    assert codec.pair_ok(s, st)
    sig = codec.decode(s_id, s)[1]
    status = codec.decode(st_id, st)[1]
    assert (sig["Enc1"], sig["Enc2"], sig["Seq8"], codec.flags(sig)) == (
        -7_000, 5, 0x34, Status.FAULT | Status.LIMIT)  # the limit's fault: latched
    assert (status["Seq"], status["CmdSeq"], status["RigTime"]) == (0x1234, 0, 1234)
    box.can(*codec.encode("HELLO", {"Version": 4, "Watchdog": 0}))
    first = box.sent_can()[0]
    assert codec.decode(*first) == ("FAULT", {"Code": 1, "Info": 3})  # it speaks up to 3


def test_the_c_can_link_moves_every_id_to_its_base() -> None:
    """The build's default base is the DBC's; on another base the box answers there only."""
    out = subprocess.run([sys.executable, "-c", "from ecp210.drivers.box.cbox import library; "
                          "print(library().can_link_base())"], capture_output=True, text=True,
                         check=True)
    assert int(out.stdout) == default_base_id() == 0x110
    codec = CanCodec(0x300)
    box = make_box(wires=WIRE_CAN, can_base=0x300)
    box.service()
    assert [i for i, _ in box.sent_can()] == [0x308]  # the power-up HEARTBEAT, on the base
    box.can(*CanCodec().encode("HELLO", {"Version": 1, "Watchdog": 50_000}))
    assert box.sent_can() == []  # the default base's HELLO is someone else's message now
    box.can(*codec.encode("HELLO", {"Version": 1, "Watchdog": 50_000}))
    ids = [i for i, _ in box.sent_can()]
    assert ids == [codec.ids[n] for n in ("INFO", "INFO_ENC", "INFO_DAC", "INFO_NAME")]
    assert ids == [0x30A, 0x30B, 0x30C, 0x30D]
    with pytest.raises(ConfigError, match="0x7f8"):
        make_box(wires=WIRE_CAN, can_base=0x7F8)


def stream_from(box: CBox, t_us: int, period_us: int) -> None:
    """A version 2 session and a stream started at ``t_us``."""
    box.inputs(t_us, 0, 0)
    box.service()
    send(box, Hello(2, 100_000))
    assert send(box, Stream(period_us)) == []


def serviced(box: CBox, t_us: int, enc1: int = 0) -> list[Tick]:
    box.inputs(t_us, enc1, 0)
    box.service()
    out = frames(box)
    assert all(isinstance(f, Tick) for f in out)
    return out  # type: ignore[return-value]


def test_a_late_service_pass_sends_each_overdue_tick_on_its_own_grid_instant() -> None:
    """Rule 8 and the catch-up of docs/protocol.md section 7: a loop 3.5 periods late sends the
    overdue TICKs one per pass, oldest first, each stamped with its latch instant and carrying
    the inputs of the pass that sent it; none is skipped."""
    box = make_box()
    stream_from(box, 10_000, 1000)
    assert serviced(box, 10_999) == []  # T_0 = 11000
    (t0,) = serviced(box, 11_040, 5)  # the first pass at or after T_0 latches it
    assert (t0.seq, t0.t_us, t0.enc1) == (0, 11_000, 5)
    late = [serviced(box, 15_500 + i, 40 + i) for i in range(6)]
    assert [[(t.seq, t.t_us, t.enc1) for t in got] for got in late] == [
        [(1, 12_000, 40)], [(2, 13_000, 41)], [(3, 14_000, 42)], [(4, 15_000, 43)], [], []]
    (t5,) = serviced(box, 16_000, 9)
    assert (t5.seq, t5.t_us, t5.enc1) == (5, 16_000, 9)  # back on the grid


def test_the_stream_timer_runs_across_the_32_bit_clock_wrap() -> None:
    start = 2**32 - 2_500
    box = make_box(now_us=start)
    stream_from(box, start, 1000)
    got = [t for k in range(1, 8) for t in serviced(box, (start + k * 1000) & 0xFFFFFFFF)]
    assert [t.seq for t in got] == list(range(7))
    assert [t.t_us for t in got] == [(start + (k + 1) * 1000) & 0xFFFFFFFF for k in range(7)]


def test_a_can_hello_stops_the_serial_stream_and_opens_version_2_on_can() -> None:
    box = make_box(wires=WIRE_SERIAL | WIRE_CAN)
    stream_from(box, 1_000, 1000)
    assert len(serviced(box, 2_000)) == 1
    box.sent_can()  # the TICK pair on the CAN wire, too
    codec = CanCodec()
    box.can(*codec.encode("HELLO", {"Version": 9, "Watchdog": 100_000}))
    assert codec.decode(*box.sent_can()[0]) == ("FAULT", {"Code": 1, "Info": 3})  # up to 3
    assert serviced(box, 5_000) == [] and box.state().stream_us == 0
    box.can(*codec.encode("HELLO", {"Version": 2, "Watchdog": 100_000}))
    assert codec.decode(*box.sent_can()[0])[1]["Version"] == 2


def test_the_can_link_streams_tick_pairs_on_the_box_timer() -> None:
    """Protocol section 7 on the CAN wire: STREAM in a version 2 session, TICK + TICK_STATUS
    at each latch instant (the DBC layout, check byte over the pair), a bad period refused
    with FAULT(255, period) and the stream left as it was, STREAM ignored in a v1 session."""
    codec = CanCodec(0x300)
    box = make_box(wires=WIRE_CAN, can_base=0x300)
    box.inputs(1_000, 0, 0)
    box.service()
    assert [codec.decode(*f)[0] for f in box.sent_can()] == ["HEARTBEAT"]  # of power-up
    box.can(*codec.encode("HELLO", {"Version": 1, "Watchdog": 100_000}))
    box.can(*codec.encode("STREAM", {"Period": 1000}))
    box.inputs(5_000, 0, 0)
    box.service()
    assert [codec.decode(*f)[0] for f in box.sent_can()] == ["INFO", "INFO_ENC", "INFO_DAC",
                                                             "INFO_NAME"]  # v1: no stream
    box.can(*codec.encode("HELLO", {"Version": 2, "Watchdog": 100_000}))
    assert codec.decode(*box.sent_can()[0])[1]["Version"] == 2
    box.can(*codec.encode("STREAM", {"Period": 1000}))  # T_0 = 6000
    box.can(*codec.encode("STREAM", {"Period": 99}))
    assert box.sent_can() == [codec.encode("FAULT", {"Code": 255, "Info": 99})]
    got = []
    for k, t in enumerate((6_000, 7_010, 8_000, 9_500)):
        box.inputs(t, 100 * k, -k)
        box.service()
        got += box.sent_can()
    assert [fid for fid, _ in got] == [codec.ids["TICK"], codec.ids["TICK_STATUS"]] * 4
    for k in range(4):
        (_, tick), (_, status) = got[2 * k], got[2 * k + 1]
        assert codec.pair_ok(tick, status)
        t, st = codec.decode(codec.ids["TICK"], tick)[1], \
            codec.decode(codec.ids["TICK_STATUS"], status)[1]
        assert (st["Seq"], t["Seq8"], st["RigTime"], t["Enc1"], t["Enc2"]) == (
            k, k, 6_000 + 1000 * k, 100 * k, -k)  # latched at the pass, stamped T_k


def test_an_estop_press_is_reported_before_the_tick_carrying_it_and_the_stream_goes_on() -> None:
    box = make_box()
    stream_from(box, 0, 1000)
    box.inputs(1_000, 0, 0, estop=True)
    box.service()
    fault, tick = frames(box)
    assert isinstance(fault, Fault) and fault.code == 2
    assert isinstance(tick, Tick) and tick.seq == 0
    assert tick.status & (Status.FAULT | Status.ESTOP) == Status.FAULT | Status.ESTOP
    (later,) = serviced(box, 2_000)  # released, still latched: the stream goes on
    assert later.seq == 1 and later.status & Status.FAULT


@pytest.mark.parametrize("bits", [16, 32])
def test_a_zero_takes_both_encoders_off_together_and_they_count_on_across_the_wrap(
        bits: int) -> None:
    """Section 8, rules 12 and 13: ZEROED carries the positions taken off; later positions
    count from there through the counters' wrap; a HELLO keeps the zero, a refused ZERO
    (enabled) and one outside version 3 change nothing."""
    box = make_box(bits)
    send(box, Hello(2, 0))
    box.inputs(100, 70_000, -50_000)  # beyond a 16-bit counter: the extension carries it
    for step in range(1, 5):
        box.inputs(100 * step, 70_000 * step // 4, -50_000 * step // 4)
        box.service()
    assert send(box, Zero(1)) == []  # a version 2 session: ignored
    send(box, Hello(3, 0))
    send(box, Cmd(1, 0, True))
    assert send(box, Zero(2)) == [Zeroed(2, 1, 70_000, -50_000)]  # enabled: refused
    send(box, Cmd(2, 0, False))
    assert send(box, Zero(0xBEEF)) == [Zeroed(0xBEEF, 0, 70_000, -50_000)]
    assert (sample(box).enc1, sample(box).enc2) == (0, 0)
    for i, pos in enumerate(range(0, -120_001, -30_000)):  # back past the power-up origin
        box.inputs(1000 + i, 70_000 + pos, -50_000 - pos)
        box.service()
        send(box, Hello(1 + i % 3, 0))  # no HELLO zeroes
        s = sample(box, i)
        assert (s.enc1, s.enc2) == (pos, -pos)


def test_the_can_link_zeroes_with_a_checked_zero_and_answers_24_bits() -> None:
    """ZERO (+14) with a wrong check byte is ignored; ZEROED (+15) carries the low byte of its
    Seq and the positions' low 24 bits (a count beyond 2^23 wraps, as SAMPLE's)."""
    codec = CanCodec()
    box = make_box(wires=WIRE_CAN)
    far = 2**23 + 5
    for step in range(0, far + 1, 30_000):  # the counters read often enough to follow
        box.inputs(step // 100, step, -7)
        box.service()
    box.inputs(far // 100, far, -7)
    box.service()
    box.sent_can()  # the heartbeats so far
    box.can(*codec.encode("HELLO", {"Version": 3, "Watchdog": 50_000}))
    assert box.sent_can()[0] == codec.encode("INFO", {"Version": 3, "Watchdog": 50_000})
    fid, data = codec.zero(0x1234)
    box.can(fid, data[:2] + bytes(((data[2] + 1) & 0xFF,)))
    assert box.sent_can() == []
    box.can(fid, data)
    ((z_id, z),) = box.sent_can()
    assert codec.decode(z_id, z) == ("ZEROED", {"Seq8": 0x34, "Result": 0,
                                                "Enc1": -2**23 + 5, "Enc2": -7})
    box.can(*codec.encode("POLL", {"Seq": 1}))
    sig = codec.decode(*box.sent_can()[0])[1]
    assert (sig["Enc1"], sig["Enc2"]) == (0, 0)
