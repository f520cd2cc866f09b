"""``ecp210 rig check`` against the emulator: passes on a healthy rig, fails on a mis-scaled one."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from ecp210.rig.cli.main import main

pytestmark = pytest.mark.realtime  # pulses timed on the wall clock against an emulator


@pytest.fixture
def emulator() -> Iterator[str]:
    proc = subprocess.Popen([sys.executable, "-m", "ecp210.rig.cli.main", "emulate", "serial"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    url = proc.stdout.readline().strip()
    assert url.startswith("serial://"), proc.stderr.read()
    yield url
    proc.terminate()
    proc.communicate(timeout=10)


def rows(out: str) -> dict[str, str]:
    """check name -> PASS/FAIL/SKIP from the table."""
    got = {}
    for line in out.splitlines()[2:-1]:
        for word in ("PASS", "FAIL", "SKIP"):
            if f"  {word}  " in line:
                got[line.split(f"  {word}  ")[0].strip()] = word
    return got


def test_healthy_rig_passes_over_the_serial_wire(emulator: str,
                                                 capsys: pytest.CaptureFixture) -> None:
    rc = main(["rig", "check", "--driver", emulator + "?watchdog=0.3&timeout=0.02&max_errors=20"])
    out = capsys.readouterr().out
    got = rows(out)
    assert rc == 0, out
    for name in ("handshake", "encoders quiet at rest", "+F moves cart 1 towards +x",
                 "-F moves cart 1 towards -x", "0 N stops cart 1",
                 "watchdog trips when commands stop", "latched rig ignores commands",
                 "re-arm clears the latch", "travel vs model (+ pulse)",
                 "travel vs model (- pulse)"):
        assert got[name] == "PASS", out
    assert out.splitlines()[-1].endswith("-> PASS")


@pytest.fixture
def scale3_config(tmp_path: Path) -> Path:
    p = tmp_path / "x3.toml"
    p.write_text("[plant.encoder]\ncounts_per_m1 = 678000.0\ncounts_per_m2 = 678000.0\n")
    return p


@pytest.mark.slow  # a second rig check over the wire; the healthy one stays in the fast subset
def test_miscalibrated_encoder_scale_fails(scale3_config: Path,
                                           capsys: pytest.CaptureFixture) -> None:
    """The box counts 3x the host's 226 000 counts/m and reports no scale of its own."""
    proc = subprocess.Popen([sys.executable, "-m", "ecp210.rig.cli.main", "emulate", "serial",
                             "--uncalibrated", "--config", str(scale3_config)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = proc.stdout.readline().strip()
        rc = main(["rig", "check", "--driver", url + "?watchdog=0.3&timeout=0.02&max_errors=20"])
    finally:
        proc.terminate()
        proc.communicate(timeout=10)
    out = capsys.readouterr().out
    assert rc == 1
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("travel vs model (+"))
    assert "FAIL" in line, out
    ratio = float(line.split("FAIL")[1].split("x the model")[0])
    assert 2.2 < ratio < 4.0  # the travel shows the factor 3 of the wrong scale


def test_lockstep_sim_skips_the_watchdog(capsys: pytest.CaptureFixture) -> None:
    assert main(["rig", "check", "--driver", "sim://"]) == 0
    got = rows(capsys.readouterr().out)
    assert got["watchdog trips when commands stop"] == "SKIP"
    assert got["+F moves cart 1 towards +x"] == "PASS"


def test_bad_arguments_are_one_line_errors(capsys: pytest.CaptureFixture) -> None:
    assert main(["rig", "check", "--driver", "sim://", "--force", "-1"]) == 2
    assert main(["rig", "check", "--driver", "bogus://x"]) == 2  # a configuration error
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "bogus://" in err[1]
