"""``ecp210 emulate <wire> --firmware <box>`` + ``ecp210 run --driver <its url>`` for the tests:
the paper's loop closed through a box in another process, in real time, with patient limits
(1 s watchdog, ``max_missed = stale_ticks = 1000``: these tests are about the box and the wire,
not about this VM's stalls)."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ecp210 import load_config, read_log
from ecp210.rig.config import dump_config
from ecp210.rig.telemetry.reader import Log

OPTS = "watchdog=1&timeout=0.02&max_errors=20"
"""The driver options of every run (patient: a 1 s watchdog, 20 bad frames tolerated)."""


STALL = 0.02
"""A host stall (s) long enough to change the paper loop's transient: the box holds the last
force through it (the watchdog is 1 s), and the paper's law in its plan geometry does not bring
cart 2 back from past its target (issue 21)."""


def stall(log: Log) -> float:
    """The longest the host's loop was away from the rig in ``log`` (s): the widest gap in its
    ticks' schedule slots (``seq``), or its latest tick (``late_us``)."""
    t = log.ticks
    gap = float(np.max(np.diff(t["seq"]), initial=1) - 1) / float(log.config["loop"]["rate"])
    return max(gap, float(np.max(t["late_us"], initial=0.0)) * 1e-6)


@dataclass(frozen=True)
class WireRun:
    log: Log
    output: str
    """What ``ecp210 run`` printed (stderr, then stdout)."""
    box: dict[str, str]
    """The emulator's closing counters (``emulator: key=value ...``)."""


def run_through(tmp_path: Path, wire: str, box: str, query: str = "",
                duration: float = 4.0) -> WireRun:
    """Run the paper config for ``duration`` s through ``emulate wire --firmware box``, the
    driver URL the emulator printed plus :data:`OPTS` and ``query`` (``&key=value...``)."""
    cfg = tmp_path / "patient.toml"
    cfg.write_text(dump_config(load_config("paper").with_overrides(  # the paper's law exactly
        loop={"max_missed": 1000}, safety={"stale_ticks": 1000},  # (test_can.py: paper_law)
        controller={"geometry": "plan"})))
    em = subprocess.Popen([sys.executable, "-m", "ecp210", "emulate", wire, "--firmware", box],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    url = em.stdout.readline().strip()  # type: ignore[union-attr]
    out = tmp_path / f"{wire}-{box}{len(query)}.mcap"
    try:
        assert url.startswith(f"{wire}://"), em.stderr.read()  # type: ignore[union-attr]
        sep = "&" if "?" in url else "?"
        run = subprocess.run([sys.executable, "-m", "ecp210", "run", "--driver",
                              f"{url}{sep}{OPTS}{query}", "--config", str(cfg),
                              "--duration", str(duration), "--out", str(out)],
                             capture_output=True, text=True, timeout=120)
    finally:
        em.terminate()
        _, err = em.communicate(timeout=10)
    assert run.returncode == 0, run.stderr
    line = next((ln for ln in err.splitlines() if ln.startswith("emulator: ")), "emulator:")
    counters = dict(kv.split("=", 1) for kv in line.split()[1:])
    return WireRun(read_log(out), run.stderr + run.stdout, counters)
