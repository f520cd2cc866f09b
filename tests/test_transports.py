"""``serial://`` over pyserial's URL handlers: ``socket://`` to ``ecp210 emulate serial
--listen tcp://...``, ``loop://`` (no box), pyserial's option names, bad URLs in one line."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import termios
from pathlib import Path
from typing import Any

import pytest

from ecp210.drivers import open_driver
from ecp210.drivers.box.emulator import SerialEmulator
from ecp210.drivers.settings import DriverSettings
from ecp210.errors import DriverConfigError, DriverInitializationError
from ecp210.rig.config import dump_config, load_config
from ecp210.rig.telemetry.reader import read_log
from ecp210.sim.settings import PlantSettings

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from rfc2217_pty import Rfc2217Server  # a tool: pyserial's server in front of the pty

pytestmark = pytest.mark.realtime

OPTS = "?watchdog=1&timeout=0.02&max_errors=20"
QUICK = DriverSettings(open_timeout=0.1)
"""A silent (or echoing) line is given up after 3 × 0.1 s (``[driver] open_timeout``)."""
CLI = [sys.executable, "-m", "ecp210.rig.cli.main"]


def listen(*args: str) -> tuple[subprocess.Popen[str], str]:
    """``ecp210 emulate serial --listen ...`` and the URL it printed."""
    proc = subprocess.Popen([*CLI, "emulate", "serial", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    return proc, proc.stdout.readline().strip()  # type: ignore[union-attr]


def stop(proc: subprocess.Popen[str]) -> dict[str, str]:
    """Terminate the emulator; its counters."""
    if proc.poll() is None:
        proc.terminate()
    _, err = proc.communicate(timeout=10)
    line = next(ln for ln in err.splitlines() if ln.startswith("emulator:"))
    return dict(kv.split("=") for kv in line.split()[1:])


@pytest.mark.slow
def test_ecp210_run_over_serial_socket_to_the_tcp_emulator_reaches_the_setpoint(
        tmp_path: Path) -> None:
    cfg = tmp_path / "patient.toml"
    paper = load_config("paper")
    cfg.write_text(dump_config(paper.with_overrides(
        loop={"max_missed": 1000}, safety={"stale_ticks": 1000})))
    proc, url = listen("--listen", "tcp://127.0.0.1:0")
    out = tmp_path / "run.mcap"
    try:
        assert url.startswith("serial://socket://127.0.0.1:"), proc.stderr.read()  # type: ignore
        port = int(url.rsplit(":", 1)[1])
        assert port > 0  # port 0 asked for: the emulator names the one it bound
        run = subprocess.run([*CLI, "run", "--driver", url + OPTS, "--config", str(cfg),
                              "--duration", "4", "--out", str(out)],
                             capture_output=True, text=True, timeout=120)
    finally:
        counters = stop(proc)
    assert run.returncode == 0, run.stderr
    log = read_log(out)
    kinds = [e.kind for e in log.events]
    assert kinds[0] == "start" and "stop" in kinds and "fault" not in kinds, log.events
    assert log.meta["driver_url"].startswith("serial://socket://")
    x2, x2d = log.ticks["x2"], paper.controller.x2d
    # the paper's law through TCP: at the setpoint
    assert abs(x2[-1] - x2d) < 0.05 * x2d, (x2[-1], run.stdout)
    assert int(counters["commands"]) > 0 and int(counters["watchdog_trips"]) == 0, counters


def test_the_tcp_emulator_serves_the_next_host_after_one_hangs_up() -> None:
    proc, url = listen("--listen", "tcp://127.0.0.1:0")
    try:
        for _ in range(2):
            with open_driver(url + OPTS) as d:
                assert d.info.protocol >= 1  # INFO came back over TCP
                d.read()
    finally:
        counters = stop(proc)
    assert int(counters["polls"]) >= 2


def test_the_tcp_emulator_listens_on_ipv6_too() -> None:
    try:
        socket.create_server(("::1", 0), family=socket.AF_INET6).close()
    except OSError:
        pytest.skip("no IPv6 loopback here")
    proc, url = listen("--listen", "tcp://[::1]:0")
    try:
        assert url.startswith("serial://socket://[::1]:"), url
        with open_driver(url + OPTS) as d:
            assert d.info.protocol >= 1
    finally:
        stop(proc)


def test_loop_url_is_a_protocol_error_not_a_missing_file() -> None:
    with pytest.raises(DriverInitializationError) as exc:
        open_driver("serial://loop://" + OPTS, settings=QUICK).open()
    msg = str(exc.value)
    assert "no box answering" in msg and "No such file" not in msg and "\n" not in msg


def test_ecp210_run_on_loop_fails_in_one_line_naming_the_cause(tmp_path: Path) -> None:
    config = tmp_path / "quick.toml"
    config.write_text("[driver]\nopen_timeout = 0.1\n", encoding="utf-8")
    run = subprocess.run([*CLI, "run", "--config", str(config), "--driver", "serial://loop://",
                          "--duration", "1", "--out", ""], capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 1
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "no box answering" in lines[0], run.stderr


def test_socket_url_without_a_listener_names_the_port() -> None:
    with socket.socket() as s:  # a port nobody listens on: bound, never listening
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        with pytest.raises(DriverInitializationError) as exc:
            open_driver(f"serial://socket://127.0.0.1:{port}").open()
    msg = str(exc.value)
    assert f"socket://127.0.0.1:{port}" in msg and "refused" in msg and "\n" not in msg


@pytest.mark.parametrize(("url", "words"), [
    ("serial:///dev/ttyUSB0?baud=9600", ("unknown option 'baud'", "baudrate", "expected")),
    ("serial:///dev/ttyUSB0?parity=X", ("parity=X", "N, E, O, M or S")),
    ("serial:///dev/ttyUSB0?stopbits=3", ("stopbits=3", "1, 1.5 or 2")),
    ("serial:///dev/ttyUSB0?baudrate=0", ("baudrate=0", "> 0")),
    ("serial:///dev/ttyUSB0?xonxoff=1", ("unknown option 'xonxoff'",)),
    ("serial://nosuch://x", ("no 'nosuch://' handler", "socket://", "rfc2217://")),
    ("serial:///dev/ttyUSB0?file=x", ("unknown option 'file'",)),  # spy://'s, not a device's
    ("serial://spy:///dev/ttyUSB0?bogus=1", ("unknown option 'bogus'", "file", "color")),
])
def test_bad_serial_urls_are_config_errors_naming_what_is_allowed(
        url: str, words: tuple[str, ...]) -> None:
    with pytest.raises(DriverConfigError) as exc:
        open_driver(url)
    assert all(w in str(exc.value) for w in words), exc.value


def test_spy_options_reach_the_handler_and_its_hexdump_goes_to_the_file(
        serve: Any, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    em = serve(SerialEmulator(PlantSettings()))
    dump = tmp_path / "spy.txt"
    with open_driver(f"serial://spy://{em.port}{OPTS}&file={dump}") as d:
        for _ in range(5):
            d.read()
            d.write(0.0)
    lines = dump.read_text().splitlines()
    assert sum(" TX " in ln for ln in lines) >= 6 and sum(" RX " in ln for ln in lines) >= 5
    assert " TX " not in capfd.readouterr().err


def test_pyserial_line_options_reach_the_port() -> None:
    master, slave = os.openpty()  # a silent box: the handshake fails, the line settings stay
    try:
        port = os.ttyname(slave)
        with pytest.raises(DriverInitializationError, match="baudrate=115200"):
            open_driver(f"serial://{port}?baudrate=115200&parity=e&stopbits=2&bytesize=7"
                        "&rtscts=1", settings=QUICK).open()
        _, _, cflag, _, ispeed, ospeed, _ = termios.tcgetattr(slave)
    finally:
        os.close(master)
        os.close(slave)
    assert ispeed == ospeed == termios.B115200
    # (a Linux pty forces CS8 without parity whatever is asked: bytesize and parity are
    # checked as accepted, not as applied)
    assert cflag & termios.CSTOPB and cflag & termios.CRTSCTS


@pytest.mark.parametrize("bad", ["udp://127.0.0.1:5000", "tcp://127.0.0.1", *(
    pytest.param(b, marks=pytest.mark.slow)  # a process each: the rest in the whole suite
    for b in ("127.0.0.1:5000", "tcp://127.0.0.1:99999", "tcp://192.0.2.1:5000"))])
def test_a_bad_listen_address_is_one_line_and_exit_2(bad: str) -> None:
    run = subprocess.run([*CLI, "emulate", "serial", "--listen", bad, "--duration", "1"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "--listen" in lines[0] and "tcp://HOST:PORT" in lines[0], lines


def test_rfc2217_url_reaches_the_box_through_a_serial_server(serve: Any,
                                                             host_loop: Any) -> None:
    """``serial://rfc2217://`` takes pyserial's own read/write path (no file descriptor):
    the handshake and a closed loop through it."""
    em = serve(SerialEmulator(PlantSettings()))
    server = Rfc2217Server(em.port)
    try:
        url = f"serial://rfc2217://127.0.0.1:{server.port}?watchdog=1&timeout=0.2&max_errors=20"
        with open_driver(url) as d:  # three threads and a telnet layer: patient timeouts
            assert d.info.protocol >= 1
            samples = host_loop(d, 0.5, lambda t, s: 0.5)
            d.write(0.0)
            timeouts = d.stats.timeouts
    finally:
        server.close()
    assert len(samples) > 50 and timeouts < len(samples) / 2
    assert em.stats.commands > 0 and em.firmware.trips == 0
    assert samples[-1].x1 > samples[0].x1  # 0.5 N pushed cart 1 forwards
