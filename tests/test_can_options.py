"""``can://`` options (issue 15): python-can's keywords and the interface's own pass through,
typed; python-can's config file is read when the URL says so; an unknown option is refused with
what is allowed; a missing vendor library is one line and exit 2."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from ecp210.drivers import open_driver
from ecp210.drivers.box.can_emulator import CanEmulator
from ecp210.errors import DriverConfigError
from ecp210.sim.settings import PlantSettings


def test_python_can_keywords_pass_through_typed() -> None:
    d = open_driver("can://virtual/x?fd=1&data_bitrate=0x1e8480&receive_own_messages=true"
                    "&bitrate=500000&rx_queue_size=64")
    assert d.bus_kwargs == {"fd": True, "data_bitrate": 2_000_000, "receive_own_messages": True,
                            "bitrate": 500_000, "rx_queue_size": 64}
    s = open_driver("can://slcan//dev/ttyACM0?tty_baudrate=115200&rtscts=1&sleep_after_open=0")
    assert (s.channel, s.bus_kwargs) == ("/dev/ttyACM0", {"tty_baudrate": 115200, "rtscts": True,
                                                          "sleep_after_open": 0.0})
    sc = open_driver("can://socketcan/can0?local_loopback=0&ignore_rx_error_frames=1")
    assert sc.bus_kwargs == {"local_loopback": False, "ignore_rx_error_frames": True}


@pytest.mark.parametrize("url,why", [
    ("can://virtual/x?bogus=1", "unknown option 'bogus' for python-can's virtual interface"),
    ("can://virtual/x?tty_baudrate=9600", "unknown option 'tty_baudrate'"),  # slcan's
    ("can://virtual/x?can_filters=1", "unknown option 'can_filters'"),
    ("can://slcan//dev/x?tty_baudrate=fast", "tty_baudrate='fast': must be an integer"),
    ("can://virtual/x?fd=maybe", "fd='maybe': must be 0/1"),
    ("can://virtual/x?section=rig", "give config= too"),
])
def test_bad_options_are_one_line_with_what_is_allowed(url: str, why: str) -> None:
    with pytest.raises(DriverConfigError, match=why) as exc:
        open_driver(url)
    msg = str(exc.value)
    assert "\n" not in msg
    if "unknown option" in msg:
        assert "allowed: " in msg and "receive_own_messages" in msg and "can://<interface>" in msg


@pytest.fixture
def can_conf(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG", "CAN_CONFIG_rig"):
        monkeypatch.delenv(var, raising=False)
    path = tmp_path / "can.ini"
    path.write_text("[default]\ninterface = virtual\nchannel = fromfile\nbitrate = 500000\n"
                    "[rig]\nchannel = rigfile\nreceive_own_messages = False\n")
    return path


def test_python_cans_config_file_is_read_when_the_url_says_so(can_conf: Path) -> None:
    d = open_driver(f"can://?config={can_conf}")
    assert (d.interface, d.channel, d.bus_kwargs) == ("virtual", "fromfile", {"bitrate": 500000})
    r = open_driver(f"can://?config={can_conf}&section=rig&bitrate=250000")
    assert (r.channel, r.bus_kwargs) == ("rigfile", {"bitrate": 250000,  # the URL's wins
                                                     "receive_own_messages": False})
    u = open_driver(f"can://virtual/fromurl?config={can_conf}")
    assert u.channel == "fromurl"
    assert open_driver("can://virtual/x").bus_kwargs == {}  # no config=: the file is not read


def test_config_default_reads_python_cans_own_files(can_conf: Path, tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HOME", str(tmp_path))
    (tmp_path / ".canrc").write_text(can_conf.read_text())
    d = open_driver("can://?config=default")
    assert (d.interface, d.channel) == ("virtual", "fromfile")
    monkeypatch.setenv("CAN_CHANNEL", "fromenv")  # python-can's variables come before files
    assert open_driver("can://?config=default").channel == "fromenv"


def test_a_run_through_a_config_file(can_conf: Path, serve: Callable) -> None:
    em = serve(CanEmulator(PlantSettings(), interface="virtual", channel="fromfile"))
    with open_driver(f"can://?config={can_conf}&watchdog=1&timeout=0.02") as d:
        assert d.info.name == em.firmware.name and d.read().seq == 1


def test_a_config_without_an_interface_or_file_is_refused(tmp_path: Path,
                                                          can_conf: Path) -> None:
    empty = tmp_path / "empty.ini"
    empty.write_text("[default]\nbitrate = 1000000\n")
    with pytest.raises(DriverConfigError, match="no python-can interface"):
        open_driver(f"can://?config={empty}")
    with pytest.raises(DriverConfigError, match="no such file"):
        open_driver(f"can://?config={tmp_path / 'none.ini'}")


@pytest.mark.parametrize("url,names", [("can://neovi/1", "python-ics"),
                                       ("can://kvaser/0", "CANlib")])
def test_a_missing_backend_is_one_line_and_exit_2(url: str, names: str) -> None:
    run = subprocess.run([sys.executable, "-m", "ecp210", "run", "--driver", url,
                          "--duration", "0.1", "--out", ""], capture_output=True, text=True,
                         timeout=120)
    lines = [ln for ln in run.stderr.splitlines() if ln.strip()]
    assert run.returncode == 2 and len(lines) == 1, run.stderr
    assert names in lines[0] and url in lines[0] and "Traceback" not in run.stderr
