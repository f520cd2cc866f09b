"""What a damaged log and a watchdog trip say (issue 23, items 10 and 12): a log that lost
messages without a CRC to say so is "damaged", never "complete"; a trip of the rig's watchdog
names the stall, the limit and what to set -- not a raw ``<Status.WATCHDOG: 2>``."""

from __future__ import annotations

import re
import time
import warnings
from pathlib import Path

import pytest
from mcap.reader import make_reader

import ecp210
from ecp210.rig.cli.main import main


@pytest.fixture(scope="module")
def reference_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    result = ecp210.run("paper", out=path, duration=2.0, handle_signals=False)
    assert result.exit_code == 0, result.message
    return path


@pytest.mark.parametrize("bit", range(8))
def test_a_flipped_bit_in_the_last_chunks_opcode_is_never_complete(
        reference_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture, bit: int) -> None:
    data = bytearray(reference_log.read_bytes())
    with open(reference_log, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    data[summary.chunk_indexes[-1].chunk_start_offset] ^= 1 << bit
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        log = ecp210.read_log(damaged)
    assert log.truncated or log.damaged
    capsys.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["log", "info", str(damaged)]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert "complete" not in first and ("TRUNCATED" in first or "DAMAGED" in first), first


def test_an_intact_log_is_complete_with_every_message(reference_log: Path) -> None:
    log = ecp210.read_log(reference_log)  # no warning
    assert not log.truncated and not log.damaged and len(log) == 2000


class Stall:
    """A controller whose step stalls the host once, at t = 0.2 s, for 0.2 s."""

    def __init__(self) -> None:
        self.done = False

    def step(self, t: float, sample: object) -> float:
        if t >= 0.2 and not self.done:
            self.done = True
            time.sleep(0.2)
        return 0.0


def test_a_watchdog_trip_names_the_stall_the_limit_and_what_to_set() -> None:
    cfg = ecp210.load_config("paper").with_overrides(
        driver={"url": "sim://?lockstep=0", "watchdog": 0.01},
        loop={"clock": "realtime", "max_missed": 100_000}, safety={"stale_ticks": 100_000})
    result = ecp210.run(cfg, controller=Stall(), out="", duration=2.0, handle_signals=False)
    assert result.exit_code == 1 and result.fault_reason == "rig-tripped", result.message
    msg = result.message
    assert "<Status" not in msg
    assert "WATCHDOG (no command within its watchdog period)" in msg
    stalled = re.search(r"the host stalled (\d+) ms between ticks \d+ and \d+ against the "
                        r"rig's watchdog of 10 ms \(\[driver\] watchdog\)", msg)
    assert stalled and int(stalled.group(1)) >= 10, msg
    assert "raise [driver] watchdog" in msg and "[loop] max_missed" in msg
    assert "[safety] stale_ticks" in msg and "docs/live.md" in msg
