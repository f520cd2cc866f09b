"""``ecp210 run``: options become validated overrides, the log holds the run, exit codes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from ecp210.rig.cli.main import main
from ecp210.rig.lab.metrics import run_metrics
from ecp210.rig.telemetry.reader import read_log


def test_lockstep_run_logs_every_tick(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "run.mcap"
    rc = main(["run", "--duration", "0.5", "--x2d", "0.015", "--out", str(out)])
    text = capsys.readouterr()
    assert rc == 0, text.err
    log = read_log(out)
    assert not log.truncated and len(log.ticks["t"]) == 500
    assert np.array_equal(log.ticks["seq"], np.arange(500))
    assert log.config["loop"]["duration"] == 0.5 and log.config["controller"]["x2d"] == 0.015
    assert {"start", "stop"} <= {e.kind for e in log.events}
    m = run_metrics(log.ticks, 0.015)
    assert f"max |u| {m.u_max:.3f} N" in text.out  # the summary is computed from the same ticks
    assert "settle (±0.5 mm)" in text.out and "late_us" in text.out


def test_bad_override_is_a_config_error(capsys: pytest.CaptureFixture) -> None:
    assert main(["run", "--x2d", "0.5", "--out", ""]) == 2
    err = capsys.readouterr().err.strip()
    assert "x2d" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize("args, says", [
    (["--driver", "bogus://x"], "unknown scheme 'bogus://'"),
    (["--driver", "sim://?speed=3"], "unknown option 'speed'"),
    (["--driver", "sim://?timeout=abc"], "timeout='abc'"),
    (["--driver", "sim://?a"], "malformed query 'a'"),
    (["--driver", "sim://host"], "sim:// takes no host"),
    (["--driver", "serial:///dev/null"], "/dev/null is a device that is not a terminal"),
    (["--driver", "serial://{file}"], "is a regular file"),
    (["--driver", "serial://{dir}"], "is a directory"),
    (["--driver", "can://slcan//dev/null"], "/dev/null is a device that is not a terminal"),
    (["--driver", "can://slcan/{file}"], "is a regular file"),
    (["--driver", "serial:///dev/ttyUSB0", "--lockstep"], "only sim:// has one"),
    (["--config", "{rate50}"], "watchdog 0.01 s"),
])
def test_configuration_errors_exit_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture,
                                                  args: list[str], says: str) -> None:
    """Malformed URLs, unknown options, a port that is no terminal, a clock the driver does not
    have, a period the rig watchdog cannot follow: refused before anything moves, exit 2."""
    (tmp_path / "file").write_text("")
    (tmp_path / "rate50.toml").write_text("[loop]\nrate = 50\n[driver]\nwatchdog = 0.010\n")
    paths = {"file": tmp_path / "file", "dir": tmp_path, "rate50": tmp_path / "rate50.toml"}
    args = [a.format(**paths) for a in args]
    assert main(["run", *args, "--duration", "0.1", "--out", ""]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ecp210: config error:") and says in err[0], err


def test_unreachable_port_is_one_line_exit_1(capsys: pytest.CaptureFixture) -> None:
    """A port that is absent (an adapter not plugged in) is the rig's failure, not the
    configuration's."""
    assert main(["run", "--driver", "serial:///dev/nonexistent-tty", "--out", ""]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "/dev/nonexistent-tty" in err[0], err


def test_travel_fault_exits_1_with_one_line(tmp_path: Path,
                                            capsys: pytest.CaptureFixture) -> None:
    cfg = tmp_path / "tight.toml"
    # the PI baseline overshoots the 2 cm step by 2 mm: through a window that ends 1 mm past it
    cfg.write_text('[controller]\ntype = "pi"\n[safety]\nx2_max = 0.021\n')
    out = tmp_path / "f.mcap"
    assert main(["run", "--config", str(cfg), "--duration", "3", "--out", str(out)]) == 1
    err = [x for x in capsys.readouterr().err.splitlines() if not x.startswith("start:")]
    assert len(err) == 1 and err[0].startswith("ecp210: fault travel-x2")
    log = read_log(out)
    assert log.ticks["x2"][-1] > 0.021 and log.ticks["u"][-1] == 0.0
    assert log.ticks["fault"][-1] > 0 and np.all(log.ticks["fault"][:-1] == 0)
    assert any(e.kind == "fault" and "travel-x2" in e.text for e in log.events)


SCRIPT = textwrap.dedent("""
    import atexit, json, sys
    import ecp210.drivers as drivers
    from ecp210.rig.cli.main import main

    writes = []
    _open = drivers.open_driver

    def open_driver(*a, **k):
        d = _open(*a, **k)
        w = d.write
        def write(f):
            writes.append(f)
            w(f)
        d.write = write
        return d

    drivers.open_driver = open_driver
    atexit.register(lambda: json.dump(writes[-5:] + [len(writes)], open(sys.argv[1], "w")))
    sys.exit(main(sys.argv[2:]))
""")


@pytest.mark.realtime
@pytest.mark.slow
@pytest.mark.parametrize(("signum", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_realtime_run_stopped_by_a_signal(tmp_path: Path, signum: int, code: int) -> None:
    out, writes = tmp_path / "rt.mcap", tmp_path / "writes.json"
    # lenient SIL watchdog and overrun limit: the sim plant's first step in each new mode can
    # take several ms, which on a real rig would rightly be a fault; here the signal is tested
    cfg = tmp_path / "rt.toml"
    cfg.write_text("[driver]\nwatchdog = 0.5\n[loop]\nmax_missed = 1000\n")
    proc = subprocess.Popen(
        [sys.executable, "-c", SCRIPT, str(writes), "run", "--realtime", "--duration", "60",
         "--config", str(cfg), "--out", str(out)],
        stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        assert proc.stderr is not None
        for line in proc.stderr:  # "start: ..." once the knobs are applied, just before tick 0
            if line.startswith("start:") or time.monotonic() > deadline:
                break
        time.sleep(1.0)
        os.kill(proc.pid, signum)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, stderr
    *last, n = json.loads(writes.read_text())
    assert last[-1] == 0.0 and n > 100  # the last force written is 0 N
    log = read_log(out)
    assert not log.truncated and len(log.ticks["t"]) > 100
    stop = [e for e in log.events if e.kind == "stop"]
    assert stop and f"exit {code}" in stop[0].text
    assert f"stopped by SIG{'INT' if code == 130 else 'TERM'}" in stdout
