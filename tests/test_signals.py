"""Signals against a running ``ecp210 run`` (issue 12, case 1): two SIGINTs 5 ms apart, in
lockstep and in real time, end every run with exit 130, 0 N written and a complete log whose
last event is the stop event -- whatever point of the run or of its shutdown they hit."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import ecp210
from ecp210.rig.config import dump_config, load_config

pytestmark = pytest.mark.realtime

RUNS = int(os.environ.get("ECP210_SIGNAL_RUNS", "6"))
"""Runs per clock (the campaign of docs/reliability.md sets 50: 100 runs)."""


def storm(tmp_path: Path, i: int, clock: str, rng: random.Random) -> tuple[int, str, Path]:
    """One run hit by SIGINT, 5 ms, SIGINT at a random moment after its start line."""
    cfg = tmp_path / "patient.toml"
    cfg.write_text(dump_config(load_config("paper").with_overrides(
        driver={"watchdog": 0.5}, loop={"max_missed": 1000}, safety={"stale_ticks": 1000})))
    out = tmp_path / f"run{i}.mcap"
    url = "sim://" if clock == "lockstep" else "sim://?lockstep=0"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ecp210", "run", "--config", str(cfg), "--driver", url,
         f"--{clock}", "--duration", "60", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    line = proc.stderr.readline()
    assert line.startswith("start: "), line
    time.sleep(rng.uniform(0.0, 0.3))
    proc.send_signal(signal.SIGINT)
    time.sleep(0.005)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, line + err, out


@pytest.mark.slow
@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_two_sigints_end_every_run_at_zero_newtons_with_a_complete_log(
        tmp_path: Path, clock: str) -> None:
    rng = random.Random(os.getpid())
    for i in range(RUNS):
        rc, err, out = storm(tmp_path, i, clock, rng)
        assert rc == 130, f"run {i}: exit {rc}\n{err}"
        log = ecp210.read_log(out)
        # complete; a SIGINT that lands before the first tick (the random delay can be ~0 after
        # the start line) leaves a log of no ticks, which is still closed with its stop event
        assert not log.truncated, f"run {i}"
        last = [e for e in log.events if e.kind != "telemetry"][-1]  # then its own summary
        assert last.kind == "stop" and last.text.startswith("sigint (exit 130); 0 N written"), \
            f"run {i}: {log.events[-3:]}"
