"""The paper's loop closed through the C firmware: ``ecp210 emulate serial --firmware c`` +
``ecp210 run --driver serial://PTY --config paper``, in real time, against the same run through
the Python emulator. Patient settings (1 s watchdog, max_missed = stale_ticks = 1000): the test is
about the box, not about this VM's stalls."""

from __future__ import annotations

from pathlib import Path

import pytest
from firmware_build import build
from wire_run import run_through

from ecp210 import load_config

pytestmark = pytest.mark.realtime


@pytest.mark.slow
def test_the_paper_loop_reaches_the_setpoint_through_the_c_firmware_as_through_python(
        tmp_path: Path) -> None:
    build("host")
    x2d = load_config("paper").controller.x2d
    final = {}
    for firmware in ("python", "c"):
        run = run_through(tmp_path, "serial", firmware)
        x2 = run.log.ticks["x2"]
        # every tick the host logged sent its command, and the box took each one (how many
        # ticks a 4 s run holds depends on this machine's stalls)
        assert int(run.box["watchdog_trips"]) == 0, firmware
        assert int(run.box["commands"]) >= len(x2) > 0, firmware
        assert abs(x2[-1] - x2d) < 0.05 * x2d, firmware  # 2 cm of error down to < 1 mm
        assert max(x2) < 1.2 * x2d, firmware
        final[firmware] = x2[-1]
    assert final["c"] == pytest.approx(final["python"], abs=0.05 * x2d)
