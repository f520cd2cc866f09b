"""The log file (issue 12, cases 8 and 9): outputs that cannot hold a log are refused before
anything moves (exit 2), an existing log is kept unless ``--force``, a log being written is
locked against a second run, and a log that fails mid-run stops the run at 0 N with exit 1."""

from __future__ import annotations

import os
import re
import resource
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import ecp210
from ecp210.rig.config import dump_config


def ecp210_run(*args: str, cwd: Path, preexec: object = None,
               timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ecp210", "run", "--config", "paper", *args],
                          capture_output=True, text=True, timeout=timeout, cwd=cwd,
                          preexec_fn=preexec)  # type: ignore[arg-type]


def one_line(run: subprocess.CompletedProcess) -> str:
    err = [ln for ln in run.stderr.strip().splitlines() if not ln.startswith("start: ")]
    assert len(err) == 1, run.stderr
    return err[0]


@pytest.mark.parametrize("kind", ["fifo", "folder", "device"])
def test_an_output_that_is_no_regular_file_is_refused_before_anything_moves(
        tmp_path: Path, kind: str) -> None:
    out = {"fifo": tmp_path / "pipe", "folder": tmp_path, "device": Path("/dev/full")}[kind]
    if kind == "fifo":
        os.mkfifo(out)
    run = ecp210_run("--duration", "0.1", "--out", str(out), cwd=tmp_path, timeout=30)
    assert run.returncode == 2 and "not a regular file" in one_line(run)
    assert str(out) in one_line(run) and "start: " not in run.stderr  # the loop never started


def test_an_existing_log_is_kept_unless_forced(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    assert ecp210_run("--duration", "0.1", "--out", str(out), cwd=tmp_path).returncode == 0
    before = out.read_bytes()
    again = ecp210_run("--duration", "0.2", "--out", str(out), cwd=tmp_path)
    assert again.returncode == 2 and "exists; pass --force" in one_line(again)
    assert out.read_bytes() == before and len(ecp210.read_log(out)) == 100
    forced = ecp210_run("--duration", "0.2", "--out", str(out), "--force", cwd=tmp_path)
    assert forced.returncode == 0 and len(ecp210.read_log(out)) == 200


@pytest.mark.realtime
def test_a_log_being_written_is_locked_against_a_second_run(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    patient = tmp_path / "patient.toml"  # no VM stall may end the first run before the second
    patient.write_text(dump_config(ecp210.load_config("paper").with_overrides(
        driver={"watchdog": 0.5}, loop={"max_missed": 1000}, safety={"stale_ticks": 1000})))
    first = subprocess.Popen(
        [sys.executable, "-m", "ecp210", "run", "--config", str(patient), "--realtime",
         "--driver", "sim://?lockstep=0", "--duration", "60", "--out", str(out)],
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, cwd=tmp_path)
    try:
        assert first.stderr is not None and first.stderr.readline().startswith("start: ")
        second = ecp210_run("--duration", "0.1", "--out", str(out), "--force", cwd=tmp_path)
        assert second.returncode == 2 and "being written by another run" in one_line(second)
    finally:
        first.send_signal(signal.SIGINT)
        first.communicate(timeout=60)
    assert first.returncode == 130
    log = ecp210.read_log(out)
    assert log.meta["clock"] == "realtime" and log.events[0].kind == "start"


def _small_disk() -> None:
    """In the child: files may not grow past 200 kB (a full disk, without mounting one)."""
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails with EFBIG instead
    resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))


@pytest.mark.realtime
@pytest.mark.parametrize("clock", ["lockstep", pytest.param("realtime", marks=pytest.mark.slow)])
def test_a_log_that_fails_mid_run_is_a_failed_run_and_says_so(tmp_path: Path,
                                                              clock: str) -> None:
    """Lockstep may finish its ticks before the telemetry thread meets the full disk; a
    real-time run stops at the next tick once it has (a 'log' fault, 0 N). Either way the run
    exits 1 and its last line says the log failed."""
    out = tmp_path / "run.mcap"
    url = "sim://" if clock == "lockstep" else "sim://?lockstep=0"
    patient = tmp_path / "patient.toml"  # no VM stall may end the real-time run first
    patient.write_text(dump_config(ecp210.load_config("paper").with_overrides(
        driver={"watchdog": 0.5}, loop={"max_missed": 1000}, safety={"stale_ticks": 1000})))
    run = ecp210_run("--config", str(patient), "--duration", "10", "--driver", url,
                     f"--{clock}", "--out", str(out), cwd=tmp_path, preexec=_small_disk)
    last = run.stderr.strip().splitlines()[-1]
    assert run.returncode == 1, run.stderr
    assert "the log failed: McapSink" in last and "File too large" in last
    ran = int(re.search(r"^(\d+) ticks in", run.stdout, re.M).group(1))
    if clock == "realtime":
        assert last.startswith("ecp210: fault log at t = ") and "0 N written" in last
        assert ran < 10_000  # it did not go on for 10 s without its log
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the file is cut short: read what it holds
        log = ecp210.read_log(out)
    assert log.truncated and len(log) <= ran
