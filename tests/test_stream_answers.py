"""Stream mode answers each box sample with at most one CMD (issue 23 item 13): a read that
finds no new sample (a host stall, a silent box) repeats the last sample to the loop, and the
command written on it is counted, not sent (a 0 N while the box holds another force is always
sent); the run's log and summary say how many.

The box streams slowly (every 50 ms) while the host reads with a 2 ms timeout, so most reads
find nothing new, as every read after a host stall does; a spy on python-can's virtual bus sees
every CMD the host sends. In a whole run the box falls silent (``Faults.disconnect_after``)."""

from __future__ import annotations

import collections
from collections.abc import Callable
from pathlib import Path

import can

import ecp210
from ecp210.drivers import open_driver
from ecp210.drivers.base import Status
from ecp210.drivers.box.can_emulator import CanEmulator
from ecp210.drivers.box.emulator import Faults
from ecp210.drivers.canmsg import CanCodec
from ecp210.rig.config import load_config
from ecp210.sim.settings import PlantSettings

SLOW = 0.05
"""The stream period (s): far longer than a read's timeout."""


def host_cmds(spy: can.BusABC) -> list[dict]:
    """Every CMD on the bus so far (its signals), in order."""
    codec = CanCodec()
    out = []
    while (msg := spy.recv(0.05)) is not None:
        got = codec.decode(msg.arbitration_id, bytes(msg.data))
        if got is not None and got[0] == "CMD":
            out.append(got[1])
    return out


def test_a_sample_is_answered_by_at_most_one_cmd(serve: Callable) -> None:
    em = serve(CanEmulator(PlantSettings(), interface="virtual", channel="answers"))
    spy = can.Bus(interface="virtual", channel="answers")
    try:
        drv = open_driver(em.url + "?stream=1&watchdog=2&max_errors=1000", period=SLOW)
        stale = 0
        with drv:
            drv.read(1.0)  # the first sample (a miss before any sample is an error)
            for _ in range(60):
                s = drv.read(0.002)
                stale += bool(s.status & Status.STALE)
                drv.write(0.5)
            drv.write(0.0)  # 0 N while the box holds 0.5 N: sent, whatever it repeats
        cmds = host_cmds(spy)
    finally:
        spy.shutdown()
    assert [c["Force"] for c in cmds if c["Enable"]][-1] == 0
    enabled = [c["Seq"] for c in cmds if c["Enable"] and c["Force"]]
    assert stale > 0  # the reads the test is about happened
    twice = {seq: n for seq, n in collections.Counter(enabled).items() if n > 1}
    assert not twice, f"samples answered by more than one CMD: {twice}"
    writes, repeats, notes = drv.stats.writes, drv.stats.cmd_repeats, drv.notes()
    assert len(enabled) + repeats + 1 == writes and repeats >= stale - 1  # 1st: read(1.0)'s
    assert len(notes) == 1 and f"{repeats} commands not sent" in notes[0]
    assert not cmds[-1]["Enable"] and cmds[-1]["Force"] == 0  # close: 0 N, always sent


def test_commands_not_sent_are_in_the_log_and_the_summary(serve: Callable,
                                                           tmp_path: Path) -> None:
    # the box falls silent 1 s after the run's first command: the ticks after it run on the
    # last sample
    em = serve(CanEmulator(PlantSettings(), interface="virtual", channel="answers-run",
                           faults=Faults(disconnect_after=1.0)))
    cfg = load_config("paper").with_overrides(
        driver={"url": f"{em.url}?stream=1&watchdog=2&timeout=0.005&max_errors=1000"},
        loop={"clock": "realtime", "max_missed": 1000},
        safety={"stale_ticks": 1000})
    out = tmp_path / "answers.mcap"
    result = ecp210.run(cfg, duration=2.0, out=out, handle_signals=False)
    assert result.exit_code == 0, result.message
    assert len(result.driver_notes) == 1 and "commands not sent" in result.driver_notes[0]
    assert f"driver: {result.driver_notes[0]}" in result.summary()
    events = [e.text for e in ecp210.read_log(out).events if e.kind == "warning"]
    assert f"driver: {result.driver_notes[0]}" in events
