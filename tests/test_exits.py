"""Every way out of ``ecp210 run`` (issue 23, items 5-7): SIGHUP, SIGQUIT and SIGTERM stop a
run as SIGINT does (0 N, the stop event, a closed log, exit 128 + N); a stop signal during the
start-up is one line and 128 + N with no half-written log; a sink that fails is a non-zero
exit."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

import ecp210
from ecp210.rig.cli.main import main
from ecp210.rig.config import dump_config, load_config


def patient(tmp_path: Path) -> Path:
    cfg = tmp_path / "patient.toml"
    cfg.write_text(dump_config(load_config("paper").with_overrides(
        driver={"watchdog": 0.5}, loop={"max_missed": 1000}, safety={"stale_ticks": 1000})))
    return cfg


@contextlib.contextmanager
def start(tmp_path: Path, *args: str) -> Iterator[subprocess.Popen[str]]:
    """``python -m ecp210 run ARGS`` with the patient config; killed if a test leaves it."""
    proc = subprocess.Popen([sys.executable, "-m", "ecp210", "run", "--config",
                             str(patient(tmp_path)), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def catches(pid: int, signum: int) -> bool:
    """The process has a handler of its own for ``signum`` (/proc: SigCgt)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) >> (signum - 1) & 1)
    return False


@pytest.mark.parametrize("signum", [signal.SIGHUP, *(pytest.param(s, marks=pytest.mark.slow)
                                                     for s in (signal.SIGQUIT, signal.SIGTERM))])
def test_a_stop_signal_mid_run_ends_it_at_zero_newtons_with_a_closed_log(
        tmp_path: Path, signum: int) -> None:
    out = tmp_path / "run.mcap"
    with start(tmp_path, "--duration", "3600", "--out", str(out)) as proc:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        assert line.startswith("start: "), line
        time.sleep(0.2)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=300)
    name = signal.Signals(signum).name
    assert proc.returncode == 128 + signum, err
    assert f"stopped by {name}" in err and "0 N written" in err
    log = ecp210.read_log(out)
    assert not log.truncated and not log.damaged
    stop = [e for e in log.events if e.kind == "stop"]
    assert len(stop) == 1
    assert stop[0].text.startswith(f"{name.lower()} (exit {128 + signum}); 0 N written")


@pytest.mark.parametrize("signum", [signal.SIGHUP, signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_during_the_start_up_is_one_line_and_leaves_no_log(
        tmp_path: Path, signum: int) -> None:
    out = tmp_path / "run.mcap"
    with start(tmp_path, "--duration", "3600", "--out", str(out)) as proc:
        deadline = time.monotonic() + 120
        while not catches(proc.pid, signal.SIGHUP):  # the start-up answers signals from here
            assert proc.poll() is None and time.monotonic() < deadline, "no start-up handler"
            time.sleep(0.001)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=300)
    name = signal.Signals(signum).name
    lines = err.strip().splitlines()
    assert proc.returncode == 128 + signum, err
    assert "Traceback" not in err
    if lines[0].startswith("start: "):  # the machine was fast: the loop had started
        assert f"stopped by {name}" in err and not ecp210.read_log(out).truncated
    else:
        assert lines == [f"ecp210: stopped by {name} during start-up, before the loop "
                         "started; nothing moved"]
        assert not out.exists()


def test_a_recording_onto_a_full_disk_is_a_non_zero_exit(tmp_path: Path) -> None:
    with start(tmp_path, "--duration", "0.5", "--out", "", "--rerun-save", "/dev/full") as proc:
        _, err = proc.communicate(timeout=300)
    assert proc.returncode == 1, err
    assert "No space left on device" in err.strip().splitlines()[-1]


@pytest.mark.parametrize("kind", ["folder", "missing folder", "junk address"])
def test_a_rerun_sink_that_cannot_work_is_refused_before_anything_moves(
        tmp_path: Path, capsys: pytest.CaptureFixture, kind: str) -> None:
    option, value = {"folder": ("--rerun-save", str(tmp_path)),
                     "missing folder": ("--rerun-save", str(tmp_path / "no" / "x.rrd")),
                     "junk address": ("--rerun-connect", "junk")}[kind]
    capsys.readouterr()
    assert main(["run", "--out", "", "-q", option, value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rerun_addr = " in err[0] and repr(value) in err[0], err


SWALLOWED = """
import gc, signal, sys

def collect(phase, info):  # the first collection once the start-up guard is in place
    if callable(signal.getsignal(signal.SIGTERM)) and not fired:
        fired.append(phase)
        signal.raise_signal(signal.SIGTERM)  # its handler raises here, inside gc's callback

fired = []
gc.callbacks.append(collect)
sys.argv = ["ecp210", "run", *sys.argv[1:]]
from ecp210.rig.cli.main import main
main()
"""
"""A stop signal whose exception is swallowed: Python runs the handler inside a gc callback
(as inside numba's compiler callbacks, where a SIGTERM under load was once lost: the run went
on for its hour), prints "Exception ignored" and goes on."""


def test_a_stop_signal_swallowed_during_the_start_up_still_stops_the_run(tmp_path: Path
                                                                          ) -> None:
    out = tmp_path / "run.mcap"
    run = subprocess.run([sys.executable, "-c", SWALLOWED, "--config", str(patient(tmp_path)),
                          "--duration", "3600", "--out", str(out)], capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 128 + signal.SIGTERM, run.stderr[-2000:]
    assert "Traceback" not in run.stderr and "Exception ignored" not in run.stderr, run.stderr
    log = ecp210.read_log(out)  # the loop stopped on it at once: 0 N, the stop event, closed
    assert not (log.truncated or log.damaged) and len(log) == 0
    assert [e.text for e in log.events if e.kind == "stop"] == ["sigterm (exit 143); 0 N written"]
