"""The host driver against the rig emulator over real pseudo-terminals: the whole wire path.

Behaviour only (convergence, flags, counters, error messages), never absolute timing; the
watchdog is raised (1 s, or 200 ms where it is the subject) because these VMs stall for tens
of ms.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from ecp210.drivers import open_driver
from ecp210.drivers.base import Status
from ecp210.drivers.box.emulator import Faults, SerialEmulator
from ecp210.drivers.box.emulator_line import TX_QUEUE, PtyLine
from ecp210.drivers.settings import DriverSettings
from ecp210.errors import DriverError, DriverInitializationError, DriverTimeoutError
from ecp210.rig.config import load_config
from ecp210.rig.session import controller_for
from ecp210.sim.settings import PlantSettings

pytestmark = pytest.mark.realtime

OPTS = "?watchdog=1&timeout=0.02&max_errors=20"
"""Tests that are not about the watchdog: 1 s, so no VM stall trips it."""
WD_OPTS = "?watchdog=0.2&timeout=0.02&max_errors=20"


class Emulator:
    """``ecp210 emulate serial`` in a subprocess."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "ecp210.rig.cli.main", "emulate", "serial", *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.url = self.proc.stdout.readline().strip()
        assert self.url.startswith("serial:///"), self.proc.stderr.read()
        self.port = self.url[len("serial://"):]

    def stop(self) -> dict[str, str]:
        """Terminate; the counters it printed."""
        if self.proc.poll() is None:
            self.proc.terminate()
        _, err = self.proc.communicate(timeout=10)
        line = next(ln for ln in err.splitlines() if ln.startswith("emulator:"))
        return dict(kv.split("=") for kv in line.split()[1:])


@pytest.fixture
def emulator() -> Iterator[Emulator]:
    em = Emulator()
    yield em
    em.stop()


@pytest.fixture
def threaded(serve: callable) -> callable:
    """An in-process emulator on a pty, served by a thread (for looking inside the firmware)."""

    def start(**kwargs: object) -> SerialEmulator:
        return serve(SerialEmulator(kwargs.pop("plant", PlantSettings()), **kwargs))

    return start


@pytest.mark.slow  # 3 s on the wall clock with a settle bound that a host stall breaks
def test_paper_controller_converges_over_the_serial_wire(
        emulator: Emulator, host_loop: callable) -> None:
    cfg = load_config("paper")
    ctl = controller_for(cfg)
    limit = cfg.safety.force_limit
    with open_driver(emulator.url + OPTS) as d:
        ctl.reset(d.read())
        samples = host_loop(d, 3.0, lambda t, s: max(-limit, min(limit, ctl.step(t, s).u)))
        d.write(0.0)
        stats = d.stats
    x2d = cfg.controller.x2d
    assert abs(samples[-1].x2 - x2d) < 0.25 * x2d  # from 2 cm of error to a few mm
    assert all(s.status & Status.ENABLED for s in samples[10:] if not s.status & Status.STALE)
    counters = emulator.stop()
    assert int(counters["polls"]) >= len(samples) - stats.timeouts
    assert int(counters["watchdog_trips"]) == 0


def test_disconnect_mid_run_raises_a_driver_error_naming_the_port(host_loop: callable) -> None:
    em = Emulator("--disconnect-after", "0.7")
    with pytest.raises(DriverError) as exc, open_driver(em.url + OPTS) as d:
        host_loop(d, 10.0, lambda t, s: 0.5)
    msg = str(exc.value)
    assert em.port in msg and "\n" not in msg
    assert em.stop()["disconnected"] == "True"


def test_host_stall_longer_than_the_watchdog_zeroes_the_force(
        emulator: Emulator, host_loop: callable) -> None:
    with open_driver(emulator.url + WD_OPTS) as d:
        host_loop(d, 0.2, lambda t, s: 1.0)
        assert d.read().status & Status.ENABLED
        time.sleep(0.8)  # the host stalls: no CMD for 4 watchdog periods
        s = d.read()
        assert s.status & Status.WATCHDOG and not s.status & Status.ENABLED
        d.write(1.0)
        assert d.read().status & Status.WATCHDOG  # latched: commands are not obeyed
        d.rearm()
        d.write(1.0)
        assert d.read().status & Status.ENABLED
    assert int(emulator.stop()["watchdog_trips"]) >= 1


def test_host_stall_applies_zero_force_inside_the_rig(
        threaded: callable, host_loop: callable) -> None:
    em = threaded(watchdog=0.1)
    with open_driver(em.url + WD_OPTS) as d:
        host_loop(d, 0.1, lambda t, s: 2.0)
        assert em.firmware.force == pytest.approx(2.0, abs=d.info.newtons_per_count)
        time.sleep(0.8)
        d.read()
        assert em.firmware.force == 0.0 and em.firmware.trips == 1


def _cli_run(tmp_path: Path, *emulator_args: str) -> tuple[subprocess.CompletedProcess,
                                                           dict[str, str], Emulator, Path]:
    """``ecp210 run`` for 10 s against ``ecp210 emulate serial *emulator_args``, with a config
    that no VM stall (of this process or of the emulator's) ends as an overrun or a stale
    sample: these tests are about what the rig or the port does. Returns the run, the
    emulator's counters, the emulator and the log's path."""
    from ecp210.rig.config import dump_config

    cfg = tmp_path / "patient.toml"
    cfg.write_text(dump_config(load_config("paper").with_overrides(
        loop={"max_missed": 1000}, safety={"stale_ticks": 1000})))
    em = Emulator(*emulator_args)
    out = tmp_path / "run.mcap"
    try:
        run = subprocess.run([sys.executable, "-m", "ecp210.rig.cli.main", "run", "--driver",
                              em.url + OPTS, "--config", str(cfg), "--duration", "10",
                              "--out", str(out)], capture_output=True, text=True, timeout=60)
    finally:
        counters = em.stop()
    return run, counters, em, out


def test_ecp210_run_refuses_a_box_with_an_absurd_dac_scale(tmp_path: Path) -> None:
    """The whole CLI against ``ecp210 emulate serial --config`` with 1e-9 N/count (it used to
    raise struct.error at the first command and log "completed"): exit 1 before any tick, one
    line naming the field, and the box got 0 N (one command, none obeyed with force)."""
    box = tmp_path / "box.toml"
    box.write_text("[plant.actuator]\nnewtons_per_count = 1e-9\n")
    run, counters, _, out = _cli_run(tmp_path, "--config", str(box))
    assert run.returncode == 1, run.stderr
    err = [ln for ln in run.stderr.strip().splitlines() if ln]
    assert len(err) == 1 and "newtons_per_count" in err[0] and "int16" in err[0], err
    assert counters["commands"] == "1" and not out.exists()


def test_emergency_stop_latches_zero_force_says_why_and_rearms(
        threaded: callable, estop_check: callable) -> None:
    em = threaded(faults=Faults(estop_at=0.4), trace=[])
    with open_driver(em.url + OPTS) as d:
        estop_check(d, em, "estop: emergency stop pressed")


@pytest.mark.slow  # the CLI end to end; the E-stop latch: the fast test above, conformance
def test_ecp210_run_stops_on_the_rigs_emergency_stop(tmp_path: Path) -> None:
    """The whole CLI: the rig's FAULT ends the run at once, exit 1, one line with the rig's
    reason; the log holds the fault event."""
    from ecp210.rig.telemetry.reader import read_log

    run, counters, _, out = _cli_run(tmp_path, "--estop-at", "1.0")
    assert run.returncode == 1 and int(counters["rig_faults"]) == 1
    last = run.stderr.strip().splitlines()[-1]
    assert "rig-tripped" in last and "estop: emergency stop pressed" in last
    assert "0 N written" in last
    log = read_log(out)
    assert [e.kind for e in log.events].count("fault") == 1
    assert log.ticks["fault"][-1] != 0 and log.ticks["u"][-1] == 0.0


def test_corrupted_bytes_are_counted_not_obeyed(threaded: callable, host_loop: callable) -> None:
    trace: list[tuple[float, int]] = []
    em = threaded(watchdog=0.1, faults=Faults(corrupt=0.004, seed=3), trace=trace)
    forces = (1.5, -1.5)
    with open_driver(em.url + "?watchdog=1&timeout=0.01&max_errors=50") as d:
        samples = host_loop(d, 1.5, lambda t, s: forces[int(t * 50) % 2])
        sent = {round(f / d.info.newtons_per_count) for f in forces}
        bad_in = d.stats.crc_errors + d.stats.protocol_errors + d.stats.timeouts
    assert bad_in > 0 and em.stats.crc_errors + em.stats.protocol_errors > 0
    assert trace and {c for _, c in trace} <= sent  # every obeyed command was one we sent
    fresh = [s for s in samples if not s.status & Status.STALE]
    assert all(abs(s.x1) < 0.1 and abs(s.x2) < 0.1 for s in fresh)
    assert [s.seq for s in fresh] == sorted({s.seq for s in fresh})


def test_dropped_frames_give_stale_samples_then_recover(
        threaded: callable, host_loop: callable) -> None:
    em = threaded(watchdog=0.1, faults=Faults(drop=0.05, seed=1))
    with open_driver(em.url + "?watchdog=1&timeout=0.01&max_errors=50") as d:
        samples = host_loop(d, 1.0, lambda t, s: 0.0)
        stale = sum(1 for s in samples if s.status & Status.STALE)
        assert d.stats.timeouts == stale > 0
        assert d.stats.reads - stale > 0.8 * d.stats.reads


def test_rig_stall_faults_the_driver_after_max_errors(
        threaded: callable, host_loop: callable) -> None:
    emu = threaded(watchdog=0.5, faults=Faults(stall=0.5, stall_at=0.3))
    with pytest.raises(DriverTimeoutError, match="no valid sample in 5 reads in a row"), \
            open_driver(emu.url + "?watchdog=0.5&timeout=0.01&max_errors=5") as d:
        host_loop(d, 3.0, lambda t, s: 0.0)


def test_version_mismatch_is_rejected_by_the_host(threaded: callable) -> None:
    em = threaded()
    em.versions = (7,)  # a box that speaks only version 7 (a v2 box also serves v1)
    with pytest.raises(DriverInitializationError, match="rejected protocol version 1"):
        open_driver(em.url).open()


@pytest.mark.parametrize("field, value", [("newtons_per_count", 1e-9),
                                          ("newtons_per_count", float("nan")),
                                          ("force_limit", float("inf")),
                                          ("counts_per_m1", -226_000.0)])
def test_a_rig_reporting_a_bad_scale_is_refused_and_gets_0_n(threaded: callable, field: str,
                                                             value: float) -> None:
    """An INFO value that is not finite, negative, or puts the force limit beyond an int16
    count: one line naming the field, and the rig is sent 0 N with the amplifier off."""
    em = threaded()
    fw = em.firmware
    honest = fw.info
    fw.info = lambda: dataclasses.replace(honest(), **{field: value})  # what INFO reports
    with pytest.raises(DriverInitializationError) as exc:
        open_driver(em.url + "?watchdog=0.5").open()
    assert field in str(exc.value) and "\n" not in str(exc.value)
    deadline = time.monotonic() + 10.0
    while em.stats.commands < 1 and time.monotonic() < deadline:  # the close's command
        time.sleep(0.01)
    assert em.stats.commands == 1 and not fw.enabled and fw.force == 0.0


QUICK = DriverSettings(open_timeout=0.1)
"""A silent box is given up after 3 × 0.1 s (``[driver] open_timeout``; 0.5 s by default)."""


def test_silent_port_and_missing_port_fail_the_handshake_naming_the_port() -> None:
    master, slave = os.openpty()
    try:
        port = os.ttyname(slave)
        with pytest.raises(DriverInitializationError,
                           match=re.escape(port) + r".* 3 HELLOs \(0\.1 s each\)"):
            open_driver(f"serial://{port}", settings=QUICK).open()
    finally:
        os.close(master)
        os.close(slave)
    with pytest.raises(DriverInitializationError, match="/dev/nonexistent-tty"):
        open_driver("serial:///dev/nonexistent-tty", settings=QUICK).open()


@pytest.mark.slow  # the CLI end to end; the driver's error is in the disconnect test
def test_ecp210_run_over_a_vanishing_port_faults_and_says_so(tmp_path: Path) -> None:
    """The whole CLI: the host faults, closes the log, exits non-zero with one line naming
    the port."""
    from ecp210.rig.telemetry.reader import read_log

    run, _, em, out = _cli_run(tmp_path, "--disconnect-after", "1.5")
    assert run.returncode != 0
    last = run.stderr.strip().splitlines()[-1]
    assert em.port in last and "disconnected" in last
    assert "0 N could NOT be written" in last  # the port is gone: say so, never claim 0 N
    log = read_log(out)
    assert len(log.ticks["seq"]) > 0
    faults = [e.text for e in log.events if e.kind == "fault"]  # the driver error is a fault
    assert len(faults) == 1 and faults[0].startswith("driver: ") and em.port in faults[0]


def test_injected_latency_delays_every_answer(threaded: callable) -> None:
    em = threaded(faults=Faults(latency=0.004))
    with open_driver(em.url + "?watchdog=1&timeout=0.2") as d:
        for _ in range(20):
            t = time.perf_counter()
            s = d.read()
            assert time.perf_counter() - t >= 0.004  # a lower bound: the reply waited
            assert not s.status & Status.STALE
            d.write(0.0)


def test_the_line_carries_baud_over_10_bytes_a_second_and_keeps_what_the_pty_refuses() -> None:
    """The emulated box's line (``emulator_line.Line``): its transmit queue holds the board
    ports' 1023 bytes and drains at baud / 10 bytes a second of rig time (8N1); bytes reach
    the pty only once shifted out, and those a full pty refuses (a host that does not read)
    stay queued, the queue full for the box to drop, count and report frames: every byte
    the line took reaches the host, none is lost."""
    line = PtyLine(baud=100_000)  # 10 kB/s: 100 µs a byte
    host = os.open(line.port, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)

    def read() -> bytes:
        got = b""
        with contextlib.suppress(BlockingIOError):
            while chunk := os.read(host, 65536):
                got += chunk
        return got

    try:
        data = bytes(range(100)) * 10
        assert line.room(0.0) == TX_QUEUE
        line.send(data, 0.0)
        assert line.room(0.0) == TX_QUEUE - 1000
        assert line.room(0.05) == TX_QUEUE - 500  # 500 bytes shifted out in 50 ms
        line.pump(0.05)
        assert read() == data[:500]  # only those
        line.send(b"\xff" * 23, 0.06)  # behind the rest: on the line from 0.1 s to 0.1023 s
        assert line.room(0.1) == TX_QUEUE - 23 and line.drained_in(0.1) == pytest.approx(23e-4)
        sent, t = 1023, 1.0
        line.pump(t)
        while line.room(t) == TX_QUEUE:  # the host reads nothing: the pty fills up
            line.send(b"\x01" * 1000, t)
            sent += 1000
            t += 1.0  # the line has shifted it out: the pty took it, or refused the rest
            line.pump(t)
        assert sent > 2000 and line.room(t + 1.0) < TX_QUEUE  # kept, not lost
        got = 500
        while line.room(t) < TX_QUEUE:  # the host reads again: the queue moves on
            got += len(read())
            t += 1.0
            line.pump(t)
        assert got + len(read()) == sent
    finally:
        os.close(host)
        line.close()


@pytest.mark.parametrize("bad", ["0", pytest.param("fast", marks=pytest.mark.slow)])
def test_a_bad_baud_is_one_line_and_exit_2(bad: str) -> None:
    run = subprocess.run([sys.executable, "-m", "ecp210.rig.cli.main", "emulate", "serial",
                          "--baud", bad, "--duration", "1"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "--baud" in lines[0] and "positive integer" in lines[0], lines
